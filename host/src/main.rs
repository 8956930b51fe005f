//! `egograsp-host`: the host tooling's command line.

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "egograsp-host", version = egograsp::build_info::VERSION,
          long_version = egograsp::build_info::long_version(), about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the Feix 33 taxonomy with its Cutkosky 17 mapping.
    Taxonomy,
    /// Print the canonical joint order.
    Joints,
}

fn main() -> Result<()> {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    match Cli::parse().command {
        Command::Taxonomy => print!("{}", egograsp_host::tables::taxonomy_table()),
        Command::Joints => print!("{}", egograsp_host::tables::joint_table()),
    }
    Ok(())
}
