//! Bounded queues between the real-time loop thread and its helper threads that take no lock.
//!
//! Why not `std::sync::mpsc`: once its other end is blocked, every send or receive takes the
//! channel's waker mutex, which the helper itself takes while it goes to sleep or wakes up.
//! A helper on the normal scheduler preempted while holding it would leave the SCHED_FIFO
//! loop waiting for it: a priority inversion. Here the values go through crossbeam's
//! lock-free `ArrayQueue`, and a receiver that waits parks its thread; a send wakes it with
//! `Thread::unpark` (one atomic swap, plus a futex wake only if it is asleep). Sending never
//! blocks, allocates or takes a lock; only the receiving helper ever waits.

use crossbeam_queue::ArrayQueue;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use std::thread::Thread;
use std::time::Duration;

/// How long a waiting receiver sleeps before looking again without being woken; a backstop
/// only, since every send and every last sender's drop wakes it.
const RECHECK: Duration = Duration::from_millis(200);

struct Shared<T> {
    queue: ArrayQueue<T>,
    senders: AtomicUsize,
    receiver_alive: AtomicBool,
    /// The receiver's thread, set the first time it waits.
    waiter: OnceLock<Thread>,
}

impl<T> Shared<T> {
    fn wake(&self) {
        if let Some(t) = self.waiter.get() {
            t.unpark();
        }
    }
}

/// Why a value was not sent; it comes back.
#[derive(Debug, PartialEq, Eq)]
pub enum TrySendError<T> {
    /// The queue is full.
    Full(T),
    /// The receiver is gone.
    Disconnected(T),
}

/// The sending end; clone it for more senders.
pub struct Sender<T> {
    shared: Arc<Shared<T>>,
}

/// The receiving end (one receiver).
pub struct Receiver<T> {
    shared: Arc<Shared<T>>,
}

/// A queue holding at most `capacity` values (at least 1).
pub fn bounded<T>(capacity: usize) -> (Sender<T>, Receiver<T>) {
    let shared = Arc::new(Shared {
        queue: ArrayQueue::new(capacity.max(1)),
        senders: AtomicUsize::new(1),
        receiver_alive: AtomicBool::new(true),
        waiter: OnceLock::new(),
    });
    (
        Sender {
            shared: shared.clone(),
        },
        Receiver { shared },
    )
}

impl<T> Sender<T> {
    /// Queues `value` and wakes the receiver; never blocks.
    pub fn try_send(&self, value: T) -> Result<(), TrySendError<T>> {
        if !self.shared.receiver_alive.load(Ordering::Acquire) {
            return Err(TrySendError::Disconnected(value));
        }
        self.shared.queue.push(value).map_err(TrySendError::Full)?;
        self.shared.wake();
        Ok(())
    }
}

impl<T> Clone for Sender<T> {
    fn clone(&self) -> Self {
        self.shared.senders.fetch_add(1, Ordering::AcqRel);
        Self {
            shared: self.shared.clone(),
        }
    }
}

impl<T> Drop for Sender<T> {
    fn drop(&mut self) {
        if self.shared.senders.fetch_sub(1, Ordering::AcqRel) == 1 {
            // The receiver may be asleep waiting: let it see that no one is left.
            self.shared.wake();
        }
    }
}

impl<T> std::fmt::Debug for Sender<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Sender({}/{})",
            self.shared.queue.len(),
            self.shared.queue.capacity()
        )
    }
}

impl<T> Receiver<T> {
    /// The oldest queued value, if any; never blocks.
    pub fn try_recv(&self) -> Option<T> {
        self.shared.queue.pop()
    }

    /// The values queued now, oldest first; never blocks.
    pub fn try_iter(&self) -> impl Iterator<Item = T> + '_ {
        std::iter::from_fn(|| self.try_recv())
    }

    /// The oldest value, waiting for one; `None` once every sender is gone and the queue is
    /// empty. Only this call ever sleeps. Call it from one thread: the first caller is the
    /// one senders wake (another would only notice within the 200 ms recheck).
    pub fn recv(&self) -> Option<T> {
        let _ = self.shared.waiter.set(std::thread::current());
        loop {
            if let Some(v) = self.shared.queue.pop() {
                return Some(v);
            }
            if self.shared.senders.load(Ordering::Acquire) == 0 {
                // A last value may have landed between the pop and the count.
                return self.shared.queue.pop();
            }
            // A send between the pop above and here leaves the unpark token set, so this
            // returns at once: no wake-up is lost.
            std::thread::park_timeout(RECHECK);
        }
    }
}

impl<T> Receiver<T> {
    /// As [`Receiver::recv`], but gives up after `timeout` (a helper that also polls
    /// something else, such as a DDS reader); `None` then too.
    pub fn recv_timeout(&self, timeout: Duration) -> Option<T> {
        let _ = self.shared.waiter.set(std::thread::current());
        if let Some(v) = self.shared.queue.pop() {
            return Some(v);
        }
        // A send between the pop and the park leaves the token set: no wake-up is lost.
        std::thread::park_timeout(timeout);
        self.shared.queue.pop()
    }

    /// Whether every sender is gone.
    pub fn disconnected(&self) -> bool {
        self.shared.senders.load(Ordering::Acquire) == 0
    }
}

impl<T> Drop for Receiver<T> {
    fn drop(&mut self) {
        self.shared.receiver_alive.store(false, Ordering::Release);
    }
}

impl<T> std::fmt::Debug for Receiver<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Receiver({}/{})",
            self.shared.queue.len(),
            self.shared.queue.capacity()
        )
    }
}

impl<T> Iterator for Receiver<T> {
    type Item = T;

    /// [`Receiver::recv`]: ends once every sender is gone.
    fn next(&mut self) -> Option<T> {
        self.recv()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    #[test]
    fn values_arrive_in_order_and_a_full_queue_gives_the_value_back() {
        let (tx, rx) = bounded(2);
        tx.try_send(1).unwrap();
        tx.try_send(2).unwrap();
        assert_eq!(tx.try_send(3), Err(TrySendError::Full(3)));
        assert_eq!(
            (rx.try_recv(), rx.try_recv(), rx.try_recv()),
            (Some(1), Some(2), None)
        );
        drop(rx);
        assert_eq!(tx.try_send(4), Err(TrySendError::Disconnected(4)));
    }

    #[test]
    fn a_waiting_receiver_wakes_on_a_send_and_ends_when_the_senders_are_gone() {
        let (tx, rx) = bounded::<u32>(4);
        let helper = std::thread::spawn(move || {
            let mut got = Vec::new();
            let mut woke_after = Vec::new();
            let t = Instant::now();
            for v in rx {
                woke_after.push(t.elapsed());
                got.push(v);
            }
            (got, woke_after)
        });
        let tx2 = tx.clone();
        std::thread::sleep(Duration::from_millis(50));
        tx.try_send(7).unwrap();
        tx2.try_send(8).unwrap();
        drop(tx);
        std::thread::sleep(Duration::from_millis(50));
        drop(tx2);
        let (got, woke_after) = helper.join().unwrap();
        assert_eq!(got, [7, 8]);
        // Woken by the send, not by the 200 ms recheck.
        assert!(
            woke_after[0] < Duration::from_millis(50 + 150),
            "{woke_after:?}"
        );
    }
}
