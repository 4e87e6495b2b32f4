//! The `ttl` command line: parses (`cli`) and dispatches (`cli::run`).

mod cli;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    quiet_on_closed_pipe();
    let missing = time_to_label::cpu::missing_features();
    if !missing.is_empty() {
        eprintln!(
            "error: this build of ttl uses CPU instructions this CPU lacks ({}); build it for this CPU with RUSTFLAGS=\"\" cargo build --release (see .cargo/config.toml)",
            missing.join(", ")
        );
        return ExitCode::from(2);
    }
    let cli = cli::Cli::parse();
    match cli::run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

/// `ttl … | head` closes standard output early: end quietly with 141 (as a process killed
/// by SIGPIPE), not with `println!`'s panic message.
fn quiet_on_closed_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let p = info.payload();
        let msg = p
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| p.downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.starts_with("failed printing to stdout") && msg.contains("Broken pipe") {
            std::process::exit(141);
        }
        default(info);
    }));
}
