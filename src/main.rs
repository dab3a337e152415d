//! `lidar-mcap`: parse, dispatch, map the outcome to an exit code (0 ok, 1 error, 2 usage).

use clap::Parser;

mod cli;

fn main() -> std::process::ExitCode {
    lidar_mcap::model::keep_freed_memory();
    let parsed = cli::Cli::parse();
    match cli::run(parsed).and_then(|()| cli::output::flush()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            // A closed pipe (`lidar-mcap info x | head`) is not an error worth reporting.
            if err.chain().any(|e| {
                e.downcast_ref::<std::io::Error>()
                    .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            }) {
                return std::process::ExitCode::SUCCESS;
            }
            eprintln!("error: {err}");
            for cause in err.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            std::process::ExitCode::FAILURE
        }
    }
}
