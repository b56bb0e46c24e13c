//! The hevsweep command line: parse arguments, call the library (`cli`), print.

use std::process::ExitCode;

use clap::Parser;

mod cli;

fn main() -> ExitCode {
    // A closed pipe (`hevsweep ... | head`) ends the program quietly, as for other Unix tools,
    // instead of panicking inside println!.
    #[cfg(unix)]
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = cli::Cli::parse();
    // The library prints nothing: its warnings come here.
    hevsweep::warn::set_sink(Some(std::sync::Arc::new(|w: &str| {
        eprintln!("warning: {w}")
    })));
    size_thread_pool();
    match cli::dispatch(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// The CPU path's threads: RAYON_NUM_THREADS when set (rayon reads it), else a Slurm task's
/// SLURM_CPUS_PER_TASK, else the CPUs of the affinity mask (rayon's default); never more than the
/// affinity mask holds.
fn size_thread_pool() {
    if std::env::var_os("RAYON_NUM_THREADS").is_some() {
        return;
    }
    let Some(n) = std::env::var("SLURM_CPUS_PER_TASK")
        .ok()
        .and_then(|v| v.trim().parse::<usize>().ok())
        .filter(|&n| n >= 1)
    else {
        return;
    };
    let avail = std::thread::available_parallelism().map_or(n, |a| a.get());
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(n.min(avail))
        .build_global();
}
