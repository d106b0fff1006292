//! Polls a participant's steps, written as a future, where its messages arrive.
//!
//! A step of the loop waits for one sample of its peer. Handed from Zenoh's receiving thread to
//! the participant's own thread, every sample costs a thread switch at each end of the round
//! trip. Polled [`Driving::OnArrival`], the step runs in the Zenoh callback that delivers the
//! sample it waited for, and publishes from there, as Zenoh's `z_pong` answers: a step then
//! passes through the threads a raw round trip does (with the services' Zenoh runtime, each
//! end's rx threads, which also send). The participant's thread still polls every tick, so that
//! timeouts fire when nothing arrives.

use std::future::Future;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Condvar, Mutex, PoisonError, TryLockError};
use std::task::{Context, Poll, Waker};
use std::time::Duration;

/// The steps of one epoch, from the barrier to the end of the run or the next restore.
pub(crate) type EpochSteps = Pin<Box<dyn Future<Output = ()> + Send>>;

/// Which thread runs a participant's steps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Driving {
    /// The Zenoh callback that queued the message a step waited for (the loop's plant and
    /// controller).
    OnArrival,
    /// The participant's own thread, which waits for each message (whoever does bursts or slow
    /// work of its own: the trajectory's window of steps, the recorder's writing).
    OnThread,
}

impl Driving {
    /// The driving to use on the low-latency transport or not. That transport writes a put to the
    /// socket in the calling thread; from Zenoh's receiving thread the loop ran slower than in
    /// the services' threads (docs/speed.md), so its steps stay in their own thread there.
    pub fn on_transport(self, lowlatency: bool) -> Driving {
        if lowlatency {
            Driving::OnThread
        } else {
            self
        }
    }
}

/// Where a participant's phase lives while it runs, shared with its subscribers' callbacks.
#[derive(Default)]
pub(crate) struct Poller {
    phase: Mutex<Option<EpochSteps>>,
    /// A poll is owed: set by whoever could not take `phase` because another poll held it,
    /// and honoured by that poll before it lets go.
    wanted: AtomicBool,
    running: AtomicBool,
    /// The phase once it has ended, dropped by its runner: a phase that panicked still holds
    /// the participant, whose session must not be closed from within a Zenoh callback.
    ended: Mutex<Option<EpochSteps>>,
    /// Wakes the thread that waits for the phase to end.
    woken: Mutex<bool>,
    wake: Condvar,
}

impl Poller {
    /// A message was queued for the participant: polls its phase here, if one is running on
    /// arrival (steps on their own thread take it from the queue themselves).
    pub(crate) fn arrived(&self) {
        if self.running.load(Ordering::SeqCst) {
            self.poll();
        }
    }

    fn wake_runner(&self) {
        *self.woken.lock().unwrap_or_else(PoisonError::into_inner) = true;
        self.wake.notify_one();
    }

    /// Polls the phase until no poll is owed. It never waits for another poll: a callback
    /// arriving meanwhile, or one made within a poll (a put delivered in this process), leaves
    /// its poll owed to the one under way.
    fn poll(&self) {
        self.wanted.store(true, Ordering::SeqCst);
        while self.wanted.load(Ordering::SeqCst) {
            let mut phase = match self.phase.try_lock() {
                Ok(phase) => phase,
                Err(TryLockError::WouldBlock) => return,
                Err(TryLockError::Poisoned(e)) => e.into_inner(),
            };
            while self.wanted.swap(false, Ordering::SeqCst) {
                let Some(future) = phase.as_mut() else { break };
                let mut cx = Context::from_waker(Waker::noop());
                // A panic must not unwind into Zenoh's thread: the phase ends, and its runner
                // finds no outcome.
                let ended = catch_unwind(AssertUnwindSafe(|| future.as_mut().poll(&mut cx)))
                    .map_or(true, |poll| poll == Poll::Ready(()));
                if ended {
                    *self.ended.lock().unwrap_or_else(PoisonError::into_inner) = phase.take();
                    self.running.store(false, Ordering::SeqCst);
                    self.wake_runner();
                }
            }
        }
    }

    /// Runs `phase` to its end, polled on each arrival and at least every `tick` (its timeouts
    /// and the time-master's absence are noticed when it is polled).
    pub(crate) fn run_on_arrival(&self, phase: EpochSteps, tick: Duration) {
        *self.phase.lock().unwrap_or_else(PoisonError::into_inner) = Some(phase);
        self.running.store(true, Ordering::SeqCst);
        loop {
            self.poll();
            if !self.running.load(Ordering::SeqCst) {
                break;
            }
            let woken = self.woken.lock().unwrap_or_else(PoisonError::into_inner);
            let (mut woken, _) = self
                .wake
                .wait_timeout_while(woken, tick, |woken| !*woken)
                .unwrap_or_else(PoisonError::into_inner);
            *woken = false;
        }
        drop(
            self.ended
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .take(),
        );
    }
}

/// Runs `phase` to its end in this thread: its waits block here ([`Driving::OnThread`]), so it
/// is ready at its first poll, and only a panic (caught, as on arrival) ends it otherwise.
pub(crate) fn run_here(mut phase: EpochSteps) {
    let mut cx = Context::from_waker(Waker::noop());
    while let Ok(Poll::Pending) = catch_unwind(AssertUnwindSafe(|| phase.as_mut().poll(&mut cx))) {}
}

/// Pending once: the participant's wait gives the thread back, to be polled again when the
/// next message arrives or at the next tick.
pub(crate) async fn until_polled_again() {
    let mut first = true;
    std::future::poll_fn(|_| {
        if std::mem::take(&mut first) {
            Poll::Pending
        } else {
            Poll::Ready(())
        }
    })
    .await
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc::channel;
    use std::sync::Arc;

    /// A phase that waits for three messages, each followed by a call to `arrived`.
    fn counting_phase(
        inbox: std::sync::mpsc::Receiver<u32>,
        done: std::sync::mpsc::Sender<u32>,
    ) -> EpochSteps {
        Box::pin(async move {
            let mut sum = 0;
            let mut seen = 0;
            while seen < 3 {
                match inbox.try_recv() {
                    Ok(v) => {
                        sum += v;
                        seen += 1;
                    }
                    Err(_) => until_polled_again().await,
                }
            }
            let _ = done.send(sum);
        })
    }

    #[test]
    fn a_phase_polled_on_arrival_ends_when_its_last_message_arrives() {
        let poller = Arc::new(Poller::default());
        let (tx, inbox) = channel();
        let (done, outcome) = channel();
        let feeder = {
            let poller = poller.clone();
            std::thread::spawn(move || {
                for v in [1, 2, 3] {
                    std::thread::sleep(Duration::from_millis(5));
                    tx.send(v).unwrap();
                    poller.arrived();
                }
            })
        };
        // A tick far longer than the test: only arrivals can end it in time.
        let started = std::time::Instant::now();
        poller.run_on_arrival(counting_phase(inbox, done), Duration::from_secs(60));
        assert!(started.elapsed() < Duration::from_secs(10));
        assert_eq!(outcome.try_recv(), Ok(6));
        feeder.join().unwrap();
    }

    #[test]
    fn an_arrival_during_a_poll_is_polled_again() {
        // A put delivered within this process calls back while the poll that made it is under
        // way: that poll must be repeated, or the message waits for the tick, a minute away.
        let poller = Arc::new(Poller::default());
        let (tx, inbox) = channel::<u32>();
        let (done, outcome) = channel();
        let within = poller.clone();
        let phase: EpochSteps = Box::pin(async move {
            tx.send(7).unwrap();
            within.arrived();
            until_polled_again().await;
            let _ = done.send(inbox.try_recv());
        });
        let started = std::time::Instant::now();
        poller.run_on_arrival(phase, Duration::from_secs(60));
        assert!(started.elapsed() < Duration::from_secs(20));
        assert_eq!(outcome.try_recv(), Ok(Ok(7)));
    }

    #[test]
    fn a_phase_run_here_waits_in_this_thread() {
        let (tx, inbox) = channel();
        let (done, outcome) = channel();
        let feeder = std::thread::spawn(move || {
            for v in [1, 2, 3] {
                std::thread::sleep(Duration::from_millis(5));
                tx.send(v).unwrap();
            }
        });
        run_here(Box::pin(async move {
            let sum: u32 = inbox.iter().take(3).sum();
            let _ = done.send(sum);
        }));
        assert_eq!(outcome.try_recv(), Ok(6));
        feeder.join().unwrap();
    }

    #[test]
    fn a_panicking_phase_ends_without_an_outcome() {
        let panicking = || -> (EpochSteps, std::sync::mpsc::Receiver<u32>) {
            let (done, outcome) = channel::<u32>();
            let phase: EpochSteps = Box::pin(async move {
                let _keep = done;
                panic!("a step panicked");
            });
            (phase, outcome)
        };
        let (phase, outcome) = panicking();
        Poller::default().run_on_arrival(phase, Duration::from_millis(1));
        assert!(outcome.try_recv().is_err());
        let (phase, outcome) = panicking();
        run_here(phase);
        assert!(outcome.try_recv().is_err());
    }
}
