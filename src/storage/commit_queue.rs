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
    /// Signalled when a commit is done: its cycles have their results (unless it panicked:
    /// then they get an error), and the turn is free.
    done: Condvar,
}

/// The turn to commit, given back (and the waiters woken) when dropped, even by a panic.
struct Turn<'a, T>(&'a CommitQueue<T>);

impl<T> Drop for Turn<'_, T> {
    fn drop(&mut self) {
        // the flag is all this guards: free the turn even if the lock is poisoned
        let mut s = self
            .0
            .state
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        s.committing = false;
        drop(s);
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
        while mine.result.get().is_none() && state.committing {
            state = self.done.wait(state).map_err(|_| super::poisoned())?;
        }
        if let Some(done) = mine.result.get() {
            return done.clone();
        }
        // unset and not committing: `mine` is still pending (a batch leaves `pending` only
        // with the turn, and the turn is given back only after its results are set), unless
        // the commit that took it panicked before it could set them
        if !state.pending.iter().any(|q| Arc::ptr_eq(q, &mine)) {
            return Err(StoreError(
                "the commit holding this cycle failed (it panicked)".into(),
            ));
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
    use std::time::{Duration, Instant};

    use super::*;

    const PATIENCE: Duration = Duration::from_secs(10);

    /// Waits until `queue` holds `n` pending items (fails after [`PATIENCE`]).
    fn until_pending<T>(queue: &CommitQueue<T>, n: usize) {
        let start = Instant::now();
        while queue.lock().unwrap().pending.len() < n {
            assert!(start.elapsed() < PATIENCE, "{n} items never queued");
            std::thread::yield_now();
        }
    }

    /// Many threads at once: every item is committed exactly once, commits never overlap,
    /// and each caller gets the result its own item was given (each failure names its item).
    #[test]
    fn every_item_is_committed_once_and_gets_its_own_result() {
        let queue = CommitQueue::<usize>::default();
        let committed = Mutex::new(Vec::new());
        let inside = AtomicBool::new(false);
        let batches = AtomicUsize::new(0);
        let result_of = |i: usize| match i % 3 {
            0 => Ok(()),
            _ => Err(format!("item {i}")),
        };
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
                                .map(|i| result_of(**i).map_err(StoreError))
                                .collect()
                        });
                        assert_eq!(result.map_err(|e| e.0), result_of(item));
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
            go.lock().unwrap().recv_timeout(PATIENCE).unwrap();
            vec![Ok(()); batch.len()]
        };
        std::thread::scope(|s| {
            let queue = &queue;
            let first = s.spawn(|| queue.commit("first", held));
            assert_eq!(open.recv_timeout(PATIENCE), Ok(1));
            // queued while "first" commits: the next commit takes both
            let a = s.spawn(|| queue.commit("a", held));
            let f = s.spawn(|| {
                let r = queue.commit("f", held);
                released_tx.send("f").unwrap();
                r
            });
            until_pending(queue, 2);
            go_tx.send(()).unwrap();
            assert!(first.join().unwrap().is_ok());
            assert_eq!(open.recv_timeout(PATIENCE), Ok(2), "a and f in one commit");
            // queued while that commit is made: its commit needs f released first
            let b = s.spawn(|| {
                queue.commit("b", |batch| {
                    let seen = released.lock().unwrap().recv_timeout(PATIENCE);
                    vec![seen.map(|_| ()).map_err(|e| StoreError(e.to_string())); batch.len()]
                })
            });
            until_pending(queue, 1);
            go_tx.send(()).unwrap();
            assert!(a.join().unwrap().is_ok());
            assert!(f.join().unwrap().is_ok());
            assert!(
                b.join().unwrap().is_ok(),
                "f was released before b's commit ended"
            );
        });
    }

    /// A commit that panics gives the turn back: the other cycle it held gets an error (not
    /// a hang), the cycle queued behind it is committed, and the queue stays usable.
    #[test]
    fn a_panicking_commit_hands_the_turn_on() {
        let queue = CommitQueue::<u8>::default();
        let (open_tx, open) = mpsc::channel::<()>();
        let (go_tx, go) = mpsc::channel::<()>();
        let go = Mutex::new(go);
        let (panic_open_tx, panic_open) = mpsc::channel::<usize>();
        let (panic_go_tx, panic_go) = mpsc::channel::<()>();
        let panic_go = Mutex::new(panic_go);
        let panicking = |batch: &[&u8]| -> Vec<Result<(), StoreError>> {
            panic_open_tx.send(batch.len()).unwrap();
            panic_go.lock().unwrap().recv_timeout(PATIENCE).unwrap();
            panic!("backend panicked");
        };
        std::thread::scope(|s| {
            let queue = &queue;
            let first = s.spawn(|| {
                queue.commit(0, |b| {
                    open_tx.send(()).unwrap();
                    go.lock().unwrap().recv_timeout(PATIENCE).unwrap();
                    vec![Ok(()); b.len()]
                })
            });
            open.recv_timeout(PATIENCE).unwrap();
            // 1 and 2 are committed together by whichever takes the turn; that commit panics
            let one = s.spawn(|| queue.commit(1, panicking));
            let two = s.spawn(|| queue.commit(2, panicking));
            until_pending(queue, 2);
            go_tx.send(()).unwrap();
            assert!(first.join().unwrap().is_ok());
            assert_eq!(panic_open.recv_timeout(PATIENCE), Ok(2));
            let behind = s.spawn(|| queue.commit(3, |b| vec![Ok(()); b.len()]));
            until_pending(queue, 1);
            panic_go_tx.send(()).unwrap();
            let (one, two) = (one.join(), two.join());
            let panicked = [&one, &two].iter().filter(|r| r.is_err()).count();
            assert_eq!(
                panicked, 1,
                "the panic reaches the caller that made the commit"
            );
            let other = [one, two].into_iter().find_map(Result::ok).unwrap();
            assert!(
                other.is_err(),
                "the other cycle of that commit gets an error"
            );
            assert!(behind.join().unwrap().is_ok());
        });
        assert!(queue.commit(4, |b| vec![Ok(()); b.len()]).is_ok());
    }
}
