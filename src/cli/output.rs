//! Standard output through one writer. Results (tables, JSON) go to stdout and every write is
//! checked: a closed pipe (`lidar-mcap info --json x.mcap | head -c 10`) ends the program with
//! status 0, any other failure (stdout on a full disk) is an error with status 1. `println!`
//! would panic on both.

use std::fmt;
use std::io::{self, Write};

/// Context of every stdout failure, so that `main` can tell a closed pipe from the rest.
pub const STDOUT: &str = "writing to standard output";

/// Writes `args` to stdout.
pub fn write(args: fmt::Arguments<'_>) -> anyhow::Result<()> {
    use anyhow::Context;
    io::stdout().lock().write_fmt(args).context(STDOUT)
}

/// Flushes stdout (the end of a `print!` without a newline).
pub fn flush() -> anyhow::Result<()> {
    use anyhow::Context;
    io::stdout().lock().flush().context(STDOUT)
}

/// `println!` that returns the write's error from the calling function.
macro_rules! outln {
    () => {
        $crate::cli::output::write(format_args!("\n"))?
    };
    ($($arg:tt)*) => {
        $crate::cli::output::write(format_args!("{}\n", format_args!($($arg)*)))?
    };
}

pub(crate) use outln;
