//! The `ddpg-pixels` command line: a thin layer over the library.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use ddpg_pixels::cli;

#[derive(Parser)]
#[command(name = "ddpg-pixels", version, about = "DDPG from pixels (and from state) on MuJoCo, headless", long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train an agent on a task; writes a run directory (config, metrics, checkpoints, videos, plots).
    Train(cli::TrainArgs),
    /// Evaluate a trained policy (deterministic) and print the mean and spread of returns.
    Eval(cli::EvalArgs),
    /// Record rollout videos of a policy (a checkpoint, or random actions) at a viewing size.
    Record(cli::RecordArgs),
    /// Compare runs (pixels vs state): a table and a learning-curve plot over seeds.
    Compare(cli::CompareArgs),
    /// Run a sweep of training runs from a spec file (tasks x obs x axes x seeds): here, --jobs
    /// at a time; one run (--index); or write a Slurm job-array script (--slurm).
    Sweep(ddpg_pixels::sweep::SweepArgs),
    /// Write one episode of a task's env under seeded random actions (states, observations,
    /// rewards, frames), to check it against dm_control (scripts/dmc-check.sh).
    Trace(ddpg_pixels::trace::TraceArgs),
    /// List the registered tasks.
    Tasks,
    /// Print the versions and capabilities found (libtorch, CUDA, MuJoCo, GL back ends).
    Doctor,
}

fn main() -> ExitCode {
    // Output piped into a reader that stops early (`| head`) ends the process quietly, as it
    // does other command-line tools, instead of failing in `print!`. Nothing here writes to a
    // pipe of its own: sweep children write to log files.
    // SAFETY: restoring the default disposition of one signal, before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    ddpg_pixels::alloc::keep_freed_memory();
    let args: Vec<String> = std::env::args().collect();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Train(mut a) => {
            a.command = args.join(" ");
            cli::train(a)
        }
        Command::Eval(a) => cli::eval(&a),
        Command::Record(a) => cli::record(&a),
        Command::Compare(a) => cli::compare(&a),
        Command::Sweep(a) => ddpg_pixels::sweep::run(&a).map_err(cli::CliError::from),
        Command::Trace(a) => ddpg_pixels::trace::run(&a),
        Command::Tasks => {
            print!("{}", cli::tasks_table());
            Ok(())
        }
        Command::Doctor => {
            let (text, ok) = ddpg_pixels::doctor::report();
            print!("{text}");
            if ok {
                Ok(())
            } else {
                Err(cli::CliError::Runtime(
                    "doctor found a problem: a missing piece or a bad setting (see above)".into(),
                ))
            }
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.code())
        }
    }
}
