//! The top-down view off the camera path: one worker thread, latest frame only.
//!
//! A top-down view at 1280x720 takes 20-30 ms; computed between camera frames it delays
//! (and, with a keep-last subscription, drops) the policy images that must go out at
//! 30 Hz. The worker holds at most one pending job: a newer one replaces it, so the view
//! is never more than one computation behind the newest frame and memory stays bounded.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;

use crate::ingest::TopDownJob;

#[derive(Default)]
struct Slot {
    pending: Option<TopDownJob>,
    busy: bool,
    closed: bool,
}

#[derive(Default)]
struct Shared {
    slot: Mutex<Slot>,
    changed: Condvar,
    superseded: AtomicU64,
}

pub struct TopDownWorker {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl TopDownWorker {
    /// Starts the thread: each job it takes goes through `compute`, and what that returns
    /// to `sink` (the node forwards it to its publishers).
    pub fn spawn<R, C, S>(mut compute: C, mut sink: S) -> Self
    where
        C: FnMut(TopDownJob) -> R + Send + 'static,
        S: FnMut(R) + Send + 'static,
    {
        let shared = Arc::new(Shared::default());
        let worker = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("topdown".into())
            .spawn(move || loop {
                let job = {
                    let mut slot = worker.slot.lock().expect("top-down slot");
                    slot.busy = false;
                    worker.changed.notify_all();
                    loop {
                        if slot.closed {
                            return;
                        }
                        if let Some(job) = slot.pending.take() {
                            slot.busy = true;
                            break job;
                        }
                        slot = worker.changed.wait(slot).expect("top-down slot");
                    }
                };
                sink(compute(job));
            })
            .expect("spawning the top-down thread");
        Self {
            shared,
            thread: Some(thread),
        }
    }

    /// Queues `job`, replacing a pending one that has not started (counted as superseded).
    pub fn submit(&self, job: TopDownJob) {
        let mut slot = self.shared.slot.lock().expect("top-down slot");
        if slot.pending.replace(job).is_some() {
            self.shared.superseded.fetch_add(1, Ordering::Relaxed);
        }
        self.shared.changed.notify_all();
    }

    /// Jobs replaced by a newer one before they started.
    pub fn superseded(&self) -> u64 {
        self.shared.superseded.load(Ordering::Relaxed)
    }

    /// Blocks until nothing is pending or running (tools and tests that want every view).
    pub fn wait_idle(&self) {
        let mut slot = self.shared.slot.lock().expect("top-down slot");
        while slot.pending.is_some() || slot.busy {
            slot = self.shared.changed.wait(slot).expect("top-down slot");
        }
    }
}

impl Drop for TopDownWorker {
    /// Stops after the running job; a pending one is dropped (shutdown should be quick).
    fn drop(&mut self) {
        self.shared.slot.lock().expect("top-down slot").closed = true;
        self.shared.changed.notify_all();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
