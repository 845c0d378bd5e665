//! Minimal reproduction, for an upstream report, of the heap allocation iceoryx2 0.10 makes on
//! every publisher loan (docs/protocols.md, "Allocation in the steady state").
//!
//! Nothing of platoon-emu is used: one `ipc::Service` publish-subscribe service of `u64`, one
//! publisher, one subscriber, a counting global allocator. After a warm-up it counts the heap
//! requests of each call separately over `ROUNDS` rounds and prints them per call:
//!
//! ```text
//! cargo run --release --example iceoryx2_loan_allocation
//! ```
//!
//! Measured on 0.10.0: `loan_uninit` 1 per call (`ChunkMutSharedState::new` puts the sample's
//! shared state in a new `Rc`, `arc_sync_policy::single_threaded`), `send` and `receive` 0,
//! `send_copy` 1 (it loans). The process exits 1 when a call allocates, so the example shows
//! at a glance whether a later iceoryx2 still does.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

use iceoryx2::prelude::*;

/// Counts every allocation request and passes it to the system allocator.
struct Counting;

static REQUESTS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        REQUESTS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        REQUESTS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Rounds counted after the warm-up.
const ROUNDS: u64 = 10_000;

/// Heap requests made by `f`.
fn requests<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = REQUESTS.load(Ordering::Relaxed);
    let r = f();
    (r, REQUESTS.load(Ordering::Relaxed) - before)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // A file prefix of its own, so that parallel runs do not meet and its files can be found.
    let prefix = format!("loanrepro{}_", std::process::id());
    let mut config = Config::default();
    config.global.prefix = FileName::new(prefix.as_bytes())?;
    let allocating = count(&config)?;
    // iceoryx2 leaves one 16-byte `<prefix>…global_mgmt` file in /dev/shm after the last node.
    for entry in std::fs::read_dir("/dev/shm")?.flatten() {
        if entry.file_name().to_string_lossy().starts_with(&prefix) {
            std::fs::remove_file(entry.path())?;
        }
    }
    if allocating {
        println!("a steady-state call allocates");
        std::process::exit(1);
    }
    Ok(())
}

/// Counts and prints the requests per call; whether any call allocated.
fn count(config: &Config) -> Result<bool, Box<dyn std::error::Error>> {
    let node = NodeBuilder::new().config(config).create::<ipc::Service>()?;
    let name = "loan-allocation-repro";
    let service = node
        .service_builder(&name.try_into()?)
        .publish_subscribe::<u64>()
        .open_or_create()?;
    let publisher = service.publisher_builder().create()?;
    let subscriber = service.subscriber_builder().create()?;

    // Warm-up: first loans and receives may set up what later calls reuse.
    for i in 0..100u64 {
        publisher.loan_uninit()?.write_payload(i).send()?;
        while subscriber.receive()?.is_some() {}
    }

    let (mut loan, mut send, mut receive, mut send_copy) = (0, 0, 0, 0);
    for i in 0..ROUNDS {
        let (sample, n) = requests(|| publisher.loan_uninit());
        loan += n;
        let sample = sample?.write_payload(i);
        let (sent, n) = requests(|| sample.send());
        send += n;
        sent?;
        let (received, n) = requests(|| subscriber.receive());
        receive += n;
        // Dropping the sample returns it to the publisher: counted with the receive.
        let (_, n) = requests(|| drop(received));
        receive += n;
        let (copied, n) = requests(|| publisher.send_copy(i));
        send_copy += n;
        copied?;
        while subscriber.receive()?.is_some() {}
    }

    let per_call = |n: u64| n as f64 / ROUNDS as f64;
    println!("iceoryx2 heap requests per call over {ROUNDS} rounds (after 100 warm-up rounds):");
    println!("  Publisher::loan_uninit  {:.3}", per_call(loan));
    println!("  SampleMut::send         {:.3}", per_call(send));
    println!("  Subscriber::receive     {:.3}", per_call(receive));
    println!("  Publisher::send_copy    {:.3}", per_call(send_copy));
    Ok(loan + send + receive + send_copy > 0)
}
