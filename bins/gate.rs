//! Attack-gate process of the emulator (started by `platoon run`).
use clap::Parser;

#[derive(Parser)]
#[command(about = "platoon-emu gate process")]
struct Cli {
    #[command(flatten)]
    args: platoon_emu::emulator::ProcessArgs,
}

fn main() -> anyhow::Result<()> {
    platoon_emu::emulator::gate::run(&Cli::parse().args)
}
