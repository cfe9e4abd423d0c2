//! The `lightplanner` command line.

mod commands;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    if let Err(missing) = cpu_supported() {
        eprintln!("error: this CPU lacks {missing}; lightplanner is built for x86-64 CPUs with AVX2, FMA and F16C");
        return ExitCode::from(2);
    }
    quiet_on_closed_stdout();
    let args = commands::Cli::parse();
    commands::init_tracing(args.verbose);
    match commands::run(args) {
        Ok(code) => code,
        Err(err) => {
            let closed = err.chain().any(|e| {
                e.downcast_ref::<std::io::Error>().is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
            });
            if closed {
                return ExitCode::SUCCESS;
            }
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
}

/// `print!` panics when standard output fails. A reader that went away (`lightplanner tasks |
/// head -1`) ends the command quietly, as for any Unix tool; any other failure (a full disk)
/// is a one-line error and exit 1, not a panic (docs/reliability.md row 24).
fn quiet_on_closed_stdout() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let payload = info.payload();
        let message = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or_default();
        if let Some(why) = message.strip_prefix("failed printing to stdout: ") {
            if why.contains("Broken pipe") {
                std::process::exit(0);
            }
            eprintln!("error: cannot write to standard output: {why}");
            std::process::exit(1);
        }
        default(info);
    }));
}

/// The binary is compiled with AVX2/FMA/F16C for the host target; refuse clearly without them.
fn cpu_supported() -> Result<(), &'static str> {
    #[cfg(target_arch = "x86_64")]
    {
        if !std::arch::is_x86_feature_detected!("avx2") {
            return Err("AVX2");
        }
        if !std::arch::is_x86_feature_detected!("fma") {
            return Err("FMA");
        }
        if !std::arch::is_x86_feature_detected!("f16c") {
            return Err("F16C");
        }
    }
    Ok(())
}
