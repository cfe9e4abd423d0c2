//! The `lightplanner` command line.

mod commands;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    if let Err(missing) = cpu_supported() {
        eprintln!("error: this CPU lacks {missing}; lightplanner is built for x86-64 CPUs with AVX2, FMA and F16C");
        return ExitCode::from(2);
    }
    let args = commands::Cli::parse();
    commands::init_tracing(args.verbose);
    match commands::run(args) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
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
