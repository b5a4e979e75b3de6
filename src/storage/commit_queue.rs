//! The group commit's queue: stations' cycles waiting for one durable commit, and whose turn it
//! is to make it. A cycle's thread waits for its own result, not for the database's lock, so
//! that a batch's cycles all go on as soon as their commit is durable (waiting for the lock,
//! they were let go one by one, each hand-over a thread wake-up while the database sat idle),
//! and the next batch's commit starts at once.

use std::sync::{Arc, Condvar, Mutex, MutexGuard, OnceLock};

use super::StoreError;

/// A cycle waiting for a group commit, and its result once committed.
struct Queued<T> {
    item: T,
    result: OnceLock<Result<(), StoreError>>,
}

struct QueueState<T> {
    /// Cycles not yet in a commit.
    pending: Vec<Arc<Queued<T>>>,
    /// A commit is being made (its cycles left `pending` with it).
    committing: bool,
}

/// Cycles (`T`: a [`super::CycleCommit`]) waiting for a group commit; at most one commit is
/// made at a time.
pub(super) struct CommitQueue<T> {
    state: Mutex<QueueState<T>>,
    /// Signalled when a commit is done: its cycles have their results, and the turn is free.
    done: Condvar,
}

/// The turn to commit, given back (and the waiters woken) when dropped, even by a panic.
struct Turn<'a, T>(&'a CommitQueue<T>);

impl<T> Drop for Turn<'_, T> {
    fn drop(&mut self) {
        if let Ok(mut s) = self.0.state.lock() {
            s.committing = false;
        }
        self.0.done.notify_all();
    }
}

impl<T> Default for CommitQueue<T> {
    fn default() -> Self {
        Self {
            state: Mutex::new(QueueState {
                pending: Vec::new(),
                committing: false,
            }),
            done: Condvar::new(),
        }
    }
}

impl<T> CommitQueue<T> {
    fn lock(&self) -> Result<MutexGuard<'_, QueueState<T>>, StoreError> {
        self.state.lock().map_err(|_| super::poisoned())
    }

    /// Queues `item` and returns its result once it is durable: committed by the thread
    /// whose turn it was (with every cycle queued by then), or by this one with every cycle
    /// queued when its turn comes. `commit_batch` gets the batch in queue order and returns
    /// one result per cycle.
    pub(super) fn commit(
        &self,
        item: T,
        commit_batch: impl FnOnce(&[&T]) -> Vec<Result<(), StoreError>>,
    ) -> Result<(), StoreError> {
        let mine = Arc::new(Queued {
            item,
            result: OnceLock::new(),
        });
        let mut state = self.lock()?;
        state.pending.push(Arc::clone(&mine));
        // unset and not committing: `mine` is still pending (a batch leaves `pending` only
        // with the turn, and the turn is given back only after its results are set)
        while mine.result.get().is_none() && state.committing {
            state = self.done.wait(state).map_err(|_| super::poisoned())?;
        }
        if let Some(done) = mine.result.get() {
            return done.clone();
        }
        state.committing = true;
        let batch = std::mem::take(&mut state.pending);
        drop(state);
        let turn = Turn(self);
        let commits: Vec<&T> = batch.iter().map(|q| &q.item).collect();
        let mut results = commit_batch(&commits).into_iter();
        for queued in &batch {
            // set once: each cycle is in exactly one batch
            let result = results
                .next()
                .unwrap_or_else(|| Err(StoreError("the batch commit lost a cycle".into())));
            let _ = queued.result.set(result);
        }
        drop(turn);
        mine.result
            .get()
            .cloned()
            .unwrap_or_else(|| Err(StoreError("group commit lost a cycle".into())))
    }
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    use std::sync::mpsc;
    use std::time::Duration;

    use super::*;

    /// Many threads at once: every item is committed exactly once, commits never overlap,
    /// and each caller gets the result its own item was given (odd items fail here).
    #[test]
    fn every_item_is_committed_once_and_gets_its_own_result() {
        let queue = CommitQueue::<usize>::default();
        let committed = Mutex::new(Vec::new());
        let inside = AtomicBool::new(false);
        let batches = AtomicUsize::new(0);
        std::thread::scope(|s| {
            for t in 0..16 {
                let (queue, committed, inside, batches) = (&queue, &committed, &inside, &batches);
                s.spawn(move || {
                    for k in 0..50 {
                        let item = t * 1000 + k;
                        let result = queue.commit(item, |batch| {
                            assert!(!inside.swap(true, Ordering::SeqCst), "commits overlap");
                            batches.fetch_add(1, Ordering::SeqCst);
                            committed.lock().unwrap().extend(batch.iter().map(|i| **i));
                            std::thread::sleep(Duration::from_micros(200));
                            inside.store(false, Ordering::SeqCst);
                            batch
                                .iter()
                                .map(|i| match *i % 2 {
                                    0 => Ok(()),
                                    _ => Err(StoreError(format!("odd {i}"))),
                                })
                                .collect()
                        });
                        match item % 2 {
                            0 => assert!(result.is_ok()),
                            _ => assert_eq!(result.map_err(|e| e.0), Err(format!("odd {item}"))),
                        }
                    }
                });
            }
        });
        let mut all = committed.into_inner().unwrap();
        all.sort_unstable();
        let expected: Vec<usize> = (0..16)
            .flat_map(|t| (0..50).map(move |k| t * 1000 + k))
            .collect();
        assert_eq!(all, expected, "each item exactly once");
        assert!(
            batches.load(Ordering::SeqCst) < 800,
            "items queued during a commit are grouped"
        );
    }

    /// The items of a finished commit go on while the next commit is still being made: the
    /// next commit here waits for a cycle of the one before it to be released.
    #[test]
    fn a_batch_is_released_before_the_next_commit_ends() {
        let queue = CommitQueue::<&str>::default();
        let (open_tx, open) = mpsc::channel::<usize>();
        let (go_tx, go) = mpsc::channel::<()>();
        let go = Mutex::new(go);
        let (released_tx, released) = mpsc::channel::<&str>();
        let released = Mutex::new(released);
        // a commit that says it is open (and how many it holds), then waits to be let go
        let held = |batch: &[&&str]| {
            open_tx.send(batch.len()).unwrap();
            go.lock().unwrap().recv().unwrap();
            vec![Ok(()); batch.len()]
        };
        std::thread::scope(|s| {
            let queue = &queue;
            let first = s.spawn(|| queue.commit("first", held));
            assert_eq!(open.recv().unwrap(), 1);
            // queued while "first" commits: the next commit takes both
            let a = s.spawn(|| queue.commit("a", held));
            let f = s.spawn(|| {
                let r = queue.commit("f", held);
                released_tx.send("f").unwrap();
                r
            });
            while queue.lock().unwrap().pending.len() < 2 {
                std::thread::yield_now();
            }
            go_tx.send(()).unwrap();
            assert!(first.join().unwrap().is_ok());
            assert_eq!(open.recv().unwrap(), 2, "a and f in one commit");
            // queued while that commit is made: its commit needs f released first
            let b = s.spawn(|| {
                queue.commit("b", |batch| {
                    let seen = released
                        .lock()
                        .unwrap()
                        .recv_timeout(Duration::from_secs(10));
                    vec![seen.map(|_| ()).map_err(|e| StoreError(e.to_string())); batch.len()]
                })
            });
            while queue.lock().unwrap().pending.is_empty() {
                std::thread::yield_now();
            }
            go_tx.send(()).unwrap();
            assert!(a.join().unwrap().is_ok());
            assert!(f.join().unwrap().is_ok());
            assert!(
                b.join().unwrap().is_ok(),
                "f was released before b's commit ended"
            );
        });
    }

    /// A commit that panics gives the turn back: the cycles queued behind it are committed,
    /// no one waits for ever.
    #[test]
    fn a_panicking_commit_hands_the_turn_on() {
        let queue = CommitQueue::<u8>::default();
        let (open_tx, open) = mpsc::channel::<()>();
        let (go_tx, go) = mpsc::channel::<()>();
        std::thread::scope(|s| {
            let queue = &queue;
            let panicking = s.spawn(move || {
                queue.commit(1, |_| {
                    open_tx.send(()).unwrap();
                    go.recv().unwrap();
                    panic!("backend panicked");
                })
            });
            open.recv().unwrap();
            let behind = s.spawn(move || queue.commit(2, |b| vec![Ok(()); b.len()]));
            std::thread::sleep(Duration::from_millis(50));
            go_tx.send(()).unwrap();
            assert!(panicking.join().is_err(), "the panic reaches its caller");
            assert!(behind.join().unwrap().is_ok());
        });
        assert!(queue.commit(3, |b| vec![Ok(()); b.len()]).is_ok());
    }
}
