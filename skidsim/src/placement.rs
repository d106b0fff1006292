//! CPU placement of a run's processes. On a small machine a Zenoh round trip between two
//! processes on one CPU costs about a third of one split across CPUs (ZENOH.md), so the
//! lockstep loop is fastest with every process of the run on the same CPU.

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

/// Pins a child process (and the threads it starts) to `cpu`.
pub fn pin_command(cmd: &mut Command, cpu: usize) {
    // SAFETY: the closure only calls sched_setaffinity, which is async-signal-safe.
    unsafe {
        cmd.pre_exec(move || set_affinity(cpu));
    }
}

/// Zenoh's runtime with one thread per pool: a sample crosses fewer threads on its way, which
/// made the paper run 16 % faster here (ZENOH.md).
const ONE_THREAD_PER_POOL: &str = "(app:(worker_threads:1),acc:(worker_threads:1),tx:(worker_threads:1),rx:(worker_threads:1),net:(worker_threads:1))";

/// For the low-latency transport, where a link's reader runs on the rx pool: the pools that
/// open links (acc, net) hand them over to rx, so the thread that reads a link also polls its
/// socket, one thread wake-up less per sample (`skidsim bench --lowlatency`: 21 400–23 100 →
/// 28 100–32 100 steps/s). The tx pool keeps its own thread: with every pool on one thread, a
/// run deadlocked in Zenoh (a gossip handler held the routing tables while it waited for a
/// link that only a task of the blocked thread could free). With the universal transport the
/// handover was slower (15 000 → 13 000 steps/s), as its tx pipeline then shares that thread.
const LINKS_ON_THEIR_READER: &str = "(app:(worker_threads:1),acc:(handover:rx),tx:(worker_threads:1),rx:(worker_threads:1),net:(handover:rx))";

/// Gives a child the Zenoh runtime that suits its transport unless the environment sets its
/// own (`ZENOH_RUNTIME` wins).
pub fn small_zenoh_runtime(cmd: &mut Command, lowlatency: bool) {
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        let runtime = if lowlatency {
            LINKS_ON_THEIR_READER
        } else {
            ONE_THREAD_PER_POOL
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
