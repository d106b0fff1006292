//! CPU placement and scheduling of a run's processes. On a small machine a Zenoh round trip
//! between two processes on one CPU costs about a third of one split across CPUs (docs/speed.md), so
//! the lockstep loop (the plant and the controller) shares one CPU, with batch scheduling.

use std::os::unix::process::CommandExt;
use std::process::Command;

fn set_affinity(cpu: usize) -> std::io::Result<()> {
    // SAFETY: cpu_set_t is plain data; sched_setaffinity reads the set we pass for this thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0 {
            Ok(())
        } else {
            Err(std::io::Error::last_os_error())
        }
    }
}

/// Linux's SCHED_BATCH for the calling thread and the threads it starts: a thread it wakes
/// does not preempt the thread that woke it.
fn set_batch_scheduling() -> std::io::Result<()> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: sched_setscheduler only reads `param`; SCHED_BATCH needs no privilege.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_BATCH, &param) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Pins a child process (and the threads it starts) to `cpu`.
pub fn pin_command(cmd: &mut Command, cpu: usize) {
    // SAFETY: the closure only calls sched_setaffinity, which is async-signal-safe.
    unsafe {
        cmd.pre_exec(move || set_affinity(cpu));
    }
}

/// Pins a process of the lockstep loop (the plant and the controller; the bench's ping and
/// pong) to `cpu`, with batch scheduling. On one CPU a step passes the CPU along a chain of
/// threads (each end's Zenoh rx threads, which step its service and send its samples); under
/// the default policy each woken thread preempts its waker, often before the waker has released
/// the lock the woken one needs, and the two bounce. Under SCHED_BATCH the woken thread runs
/// when the waker blocks, so a step costs only the context switches of its chain of threads
/// (docs/speed.md).
pub fn pin_loop_command(cmd: &mut Command, cpu: usize) {
    // SAFETY: the closure only calls sched_setaffinity and sched_setscheduler, both
    // async-signal-safe.
    unsafe {
        cmd.pre_exec(move || {
            set_affinity(cpu)?;
            set_batch_scheduling()
        });
    }
}

/// Zenoh's runtime for the universal transport: every pool but app handed over to rx, which has
/// two threads. The thread that reads a link polls its socket (acc accepts, net connects) and
/// sends what a callback put (tx), so a step stays on the thread its sample arrived on, with
/// no wake-up of a tx thread (docs/speed.md). The second
/// thread is for a put that waits for a full queue inside a callback (a peer that stopped
/// reading): with one thread nothing else is then sent, heartbeats included, and the time-master
/// restarted the plant as hung; with two, the other thread still polls and sends, so the loop
/// goes on once the peer reads again, and Zenoh drops a peer still stalled after
/// `wait_before_close` (`skidsim/tests/observer.rs`).
const UNIVERSAL_RUNTIME: &str = "(app:(worker_threads:1),rx:(worker_threads:2),tx:(handover:rx),acc:(handover:rx),net:(handover:rx))";

/// Zenoh's runtime for the low-latency transport: one thread per pool, none handed over. The
/// low-latency transport writes to a link from the sending thread, under the link's lock; with
/// acc and net handed to rx, runs with a restart stalled now and then, and never with this one
/// (docs/speed.md). In
/// `gdb`, Zenoh's gossip handler held the routing tables while its send waited for the link's
/// socket, whose readiness only the rx pool's other thread could deliver, and that thread waited
/// for the tables. Every pool on one thread stalled the same way at the start of runs.
const LOWLATENCY_RUNTIME: &str = "(app:(worker_threads:1),acc:(worker_threads:1),tx:(worker_threads:1),rx:(worker_threads:1),net:(worker_threads:1))";

/// Gives a child Zenoh's small runtime for its transport unless the environment sets its own
/// (`ZENOH_RUNTIME` wins).
pub fn small_zenoh_runtime(cmd: &mut Command, lowlatency: bool) {
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        let runtime = if lowlatency {
            LOWLATENCY_RUNTIME
        } else {
            UNIVERSAL_RUNTIME
        };
        cmd.env("ZENOH_RUNTIME", runtime);
    }
}

/// Pins the calling thread (and the threads it starts from now on) to `cpu`; a failure only
/// costs speed, so it is logged, not fatal.
pub fn pin_current_thread(cpu: usize) {
    if let Err(e) = set_affinity(cpu) {
        eprintln!("warning: could not pin to CPU {cpu}: {e}");
    }
}

#[cfg(test)]
mod tests {
    use super::UNIVERSAL_RUNTIME;

    /// compose.yaml spells the same runtime out as its default (YAML cannot use the constant):
    /// a change to one must reach the other.
    #[test]
    fn compose_defaults_to_the_universal_runtime() {
        let compose = include_str!("../../compose.yaml");
        let default = format!("ZENOH_RUNTIME: \"${{ZENOH_RUNTIME:-{UNIVERSAL_RUNTIME}}}\"");
        assert!(compose.contains(&default), "compose.yaml lacks {default}");
    }
}
