//! `docs/cli.md`: every subcommand's long help, nested ones included, rendered from these clap
//! types at a fixed width of 100 columns, so the flags in the docs never drift from the binary.
//! The test fails when the file is stale; `UPDATE_CLI_DOC=1 cargo test --release --bin lidar-mcap
//! cli_doc` rewrites it.

use clap::CommandFactory;

const WIDTH: usize = 100;
const PATH: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/docs/cli.md");
const REGENERATE: &str = "UPDATE_CLI_DOC=1 cargo test --release --bin lidar-mcap cli_doc";

/// The whole page: a header, then one section per command in depth-first order.
fn render() -> String {
    let mut root = super::Cli::command()
        .term_width(WIDTH)
        .max_term_width(WIDTH);
    root.build();
    let mut out = format!(
        "# Command-line reference\n\n\
         Generated from the binary's clap definitions (`src/cli/`): the long help of every \
         command,\nrendered at {WIDTH} columns. Do not edit by hand; after changing a flag or \
         its help, regenerate it\nwith\n\n```text\n{REGENERATE}\n```\n\n\
         and commit the result (`cargo test` fails while this page is stale).\n\n"
    );
    let mut toc = String::new();
    let mut body = String::new();
    section(&mut root, "lidar-mcap", 0, &mut toc, &mut body);
    out.push_str(&toc);
    out.push('\n');
    out.push_str(&body);
    out
}

fn section(cmd: &mut clap::Command, path: &str, depth: usize, toc: &mut String, body: &mut String) {
    let anchor: String = path
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect();
    toc.push_str(&format!("{}- [`{path}`](#{anchor})\n", "  ".repeat(depth)));
    let help = cmd.render_long_help().to_string();
    let help: String = help
        .lines()
        .map(|l| l.trim_end().to_string() + "\n")
        .collect();
    body.push_str(&format!("## {path}\n\n```text\n{}```\n\n", help));
    let names: Vec<String> = cmd
        .get_subcommands()
        .filter(|s| s.get_name() != "help")
        .map(|s| s.get_name().to_string())
        .collect();
    for name in names {
        let sub = cmd.find_subcommand_mut(&name).expect("listed subcommand");
        section(sub, &format!("{path} {name}"), depth + 1, toc, body);
    }
}

#[test]
fn cli_doc_matches_the_long_help() {
    let fresh = render();
    if std::env::var_os("UPDATE_CLI_DOC").is_some_and(|v| v == "1") {
        std::fs::write(PATH, &fresh).expect("write docs/cli.md");
        return;
    }
    let stored = std::fs::read_to_string(PATH).unwrap_or_default();
    if stored != fresh {
        let line = stored
            .lines()
            .zip(fresh.lines())
            .position(|(a, b)| a != b)
            .map_or_else(|| "the end".to_string(), |i| format!("line {}", i + 1));
        panic!(
            "docs/cli.md is stale (first difference at {line}); regenerate it with\n    {REGENERATE}"
        );
    }
}
