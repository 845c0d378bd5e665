//! Attack-gate process of the emulator (started by `platoon run`).
use clap::Parser;

// Counts allocations so the run report can prove the steady-state loop makes none.
#[global_allocator]
static ALLOCATOR: platoon_emu::ipc::alloc::CountingAllocator =
    platoon_emu::ipc::alloc::CountingAllocator;

#[derive(Parser)]
#[command(about = "platoon-emu gate process")]
struct Cli {
    #[command(flatten)]
    args: platoon_emu::emulator::ProcessArgs,
}

fn main() -> anyhow::Result<()> {
    Ok(platoon_emu::emulator::gate::run(&Cli::parse().args)?)
}
