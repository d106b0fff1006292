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
/// made the paper run 16 % faster here (ZENOH.md). Tried and left, with the low-latency
/// transport: handing the acc and net pools to rx (28 000–32 000 steps/s instead of
/// 21 000–23 000) stalled 2 of 80 runs with a restart, against 0 of 80 with this one. In `gdb`,
/// Zenoh's gossip handler held the routing tables while its send waited for the link's socket,
/// whose readiness only the rx pool's other thread could deliver, and that thread waited for the
/// tables. Every pool on one thread stalled the same way at the start of runs.
const ONE_THREAD_PER_POOL: &str = "(app:(worker_threads:1),acc:(worker_threads:1),tx:(worker_threads:1),rx:(worker_threads:1),net:(worker_threads:1))";

/// Gives a child Zenoh's small runtime unless the environment sets its own (`ZENOH_RUNTIME`
/// wins).
pub fn small_zenoh_runtime(cmd: &mut Command) {
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        cmd.env("ZENOH_RUNTIME", ONE_THREAD_PER_POOL);
    }
}

/// Pins the calling thread (and the threads it starts from now on) to `cpu`; a failure only
/// costs speed, so it is logged, not fatal.
pub fn pin_current_thread(cpu: usize) {
    if let Err(e) = set_affinity(cpu) {
        eprintln!("warning: could not pin to CPU {cpu}: {e}");
    }
}
