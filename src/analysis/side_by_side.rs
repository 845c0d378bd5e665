//! Independent jobs on a few worker threads, their results heard on the calling thread: the
//! analysis runs followers' peak problems and whole strategies this way on two cores. Which
//! worker runs a job never changes its result; only the order results arrive in depends on
//! timing, and callers that need an order restore it from the index.

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Runs `job` on each of `items` on `workers` threads (at least one), handing the items out in
/// their order; `done` hears each `(index, result)` on the calling thread as it ends. Once
/// `done` breaks, no further item is handed out (jobs under way finish; their results are
/// dropped).
pub fn side_by_side<T: Sync, R: Send>(
    items: &[T],
    workers: usize,
    job: impl Fn(&T) -> R + Sync,
    mut done: impl FnMut(usize, R) -> ControlFlow<()>,
) {
    let next = AtomicUsize::new(0);
    let (tx, rx) = crossbeam::channel::unbounded();
    std::thread::scope(|scope| {
        for _ in 0..workers.clamp(1, items.len().max(1)) {
            let (tx, next, job) = (tx.clone(), &next, &job);
            scope.spawn(move || loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                let Some(item) = items.get(k) else { break };
                if tx.send((k, job(item))).is_err() {
                    break;
                }
            });
        }
        drop(tx);
        // Every worker drops its sender when it ends, so this loop ends.
        for (k, result) in rx.iter() {
            if done(k, result).is_break() {
                next.store(items.len(), Ordering::Relaxed);
                break;
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every item is run once and heard once, whatever the workers; after a break nothing
    /// more is heard.
    #[test]
    fn every_item_heard_once_and_a_break_stops() {
        let items: Vec<u64> = (0..20).collect();
        for workers in [0, 1, 2, 5] {
            let mut heard = vec![None; items.len()];
            side_by_side(
                &items,
                workers,
                |x| x * x,
                |k, r| {
                    assert!(heard[k].is_none(), "item {k} heard twice");
                    heard[k] = Some(r);
                    ControlFlow::Continue(())
                },
            );
            let want: Vec<Option<u64>> = items.iter().map(|x| Some(x * x)).collect();
            assert_eq!(heard, want, "{workers} workers");
        }
        // After a break nothing more is heard, and the call still returns (the jobs under way
        // end). How many jobs ran depends on timing, so it is not asserted.
        let mut count = 0;
        side_by_side(
            &items,
            2,
            |x| x + 1,
            |_, _| {
                count += 1;
                ControlFlow::Break(())
            },
        );
        assert_eq!(count, 1);
    }
}
