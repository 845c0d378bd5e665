//! Vehicle-controller process of the emulator (started by `platoon run`, or by hand for
//! `--external`).
use clap::Parser;

// Counts allocations so the run report can prove the steady-state loop makes none.
#[global_allocator]
static ALLOCATOR: platoon_emu::ipc::alloc::CountingAllocator =
    platoon_emu::ipc::alloc::CountingAllocator;

#[derive(Parser)]
#[command(about = "platoon-emu vehicle controller process")]
struct Cli {
    #[command(flatten)]
    args: platoon_emu::emulator::ProcessArgs,
    /// Follower id (1..=N).
    #[arg(long)]
    id: usize,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    Ok(platoon_emu::emulator::vehicle::run(&cli.args, cli.id)?)
}
