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

/// Zenoh's runtime for the universal transport: one thread for each of app, tx, acc and net,
/// two for rx. A service steps inside the Zenoh callback of the sample that completes a step,
/// on an rx thread, and its puts wake the links' tx tasks. Were tx handed over to rx, the task
/// woken last would sit in that rx thread's LIFO slot, which Tokio's other workers cannot
/// steal: when the same thread went on to step again in the same poll and its put found that
/// link's queue full, it waited for the very task it held, until Zenoh closed the link after
/// `wait_before_close` (a non-blocking Python federate lost its link to the plant in about one
/// run in six; routers stalled the same way, docs/hosts.md). Woken from an rx thread, a task
/// of the tx runtime goes to that runtime's queue, where its own thread runs it. Acc and net
/// have threads of their own as well: with them handed to rx (and tx on its thread), Zenoh
/// dropped a peer that had stopped reading after 5 s although it read again
/// (`skidsim/tests/observer.rs`), likely because a link's socket is polled by the runtime that
/// accepted or connected it, whose threads were the rx ones waiting in the put. The second rx
/// thread keeps the other links read while one waits in a put (docs/speed.md).
const UNIVERSAL_RUNTIME: &str = "(app:(worker_threads:1),rx:(worker_threads:2),tx:(worker_threads:1),acc:(worker_threads:1),net:(worker_threads:1))";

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
    use std::process::Command;
    use std::time::{Duration, Instant};

    use zenoh::qos::CongestionControl;
    use zenoh::Wait;

    use super::UNIVERSAL_RUNTIME;

    /// Samples a callback puts in one go, more than a link's queue holds.
    const BURST: usize = 200;

    fn peer(listen: Option<&str>, connect: Option<&str>) -> zenoh::Session {
        let mut config = zenoh::Config::default();
        let mut set = |key: &str, value: String| config.insert_json5(key, &value).unwrap();
        set("mode", "\"peer\"".into());
        set("scouting/multicast/enabled", "false".into());
        set(
            "listen/endpoints",
            format!("{:?}", listen.into_iter().collect::<Vec<_>>()),
        );
        set(
            "connect/endpoints",
            format!("{:?}", connect.into_iter().collect::<Vec<_>>()),
        );
        zenoh::open(config).wait().unwrap()
    }

    /// A service steps inside the callback of the sample that completes a step and may step
    /// several times in one poll: a burst of Block puts from a callback reaches the peer with
    /// the services' runtime. With tx handed over to rx the link's tx task waited in the
    /// callback thread's LIFO slot and Zenoh closed the link after 5 s, 2 of 200 samples sent.
    /// Zenoh reads `ZENOH_RUNTIME` once per process: the burst runs in a child of this binary.
    #[test]
    fn a_burst_of_puts_in_a_callback_reaches_the_peer_with_the_services_runtime() {
        let out = Command::new(std::env::current_exe().unwrap())
            .args(["--exact", "placement::tests::put_burst_in_a_callback"])
            .args(["--ignored", "--nocapture", "--test-threads", "1"])
            .env("ZENOH_RUNTIME", UNIVERSAL_RUNTIME)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && stdout.contains("1 passed"),
            "{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }

    #[test]
    #[ignore = "run by the test above, in a process of its own with the services' runtime"]
    fn put_burst_in_a_callback() {
        let port = skidsim_lockstep::network::free_loopback_port().unwrap();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let sender = peer(Some(&endpoint), None);
        let publisher = sender
            .declare_publisher("burst/x")
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .unwrap();
        let _trigger = sender
            .declare_subscriber("burst/go")
            .callback(move |_| {
                for _ in 0..BURST {
                    publisher.put(vec![0u8; 300]).wait().unwrap();
                }
            })
            .wait()
            .unwrap();
        let receiver = peer(None, Some(&endpoint));
        let samples = receiver.declare_subscriber("burst/x").wait().unwrap();
        // The trigger is sent again until the sender's subscription has reached the receiver.
        let deadline = Instant::now() + Duration::from_secs(20);
        let mut received = 0;
        while received == 0 && Instant::now() < deadline {
            receiver.put("burst/go", "go").wait().unwrap();
            if samples
                .recv_timeout(Duration::from_millis(200))
                .unwrap()
                .is_some()
            {
                received = 1;
            }
        }
        while received < BURST {
            match samples.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
                Ok(Some(_)) => received += 1,
                _ => break,
            }
        }
        assert_eq!(
            received, BURST,
            "the peer got {received} of the burst's {BURST} samples"
        );
    }

    /// compose.yaml spells the same runtime out as its default (YAML cannot use the constant):
    /// a change to one must reach the other.
    #[test]
    fn compose_defaults_to_the_universal_runtime() {
        let compose = include_str!("../../compose.yaml");
        let default = format!("ZENOH_RUNTIME: \"${{ZENOH_RUNTIME:-{UNIVERSAL_RUNTIME}}}\"");
        assert!(compose.contains(&default), "compose.yaml lacks {default}");
    }
}
