use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "ddpg-pixels", version, about = "DDPG from pixels on MuJoCo, headless")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the versions and capabilities found (libtorch, CUDA, MuJoCo, GL back ends).
    Doctor,
}

fn main() {
    let cli = Cli::parse();
    match cli.command {
        Command::Doctor => {
            let (text, ok) = ddpg_pixels::doctor::report();
            print!("{text}");
            std::process::exit(if ok { 0 } else { 1 });
        }
    }
}
