//! A run with every participant in this test's process: the time-master's library
//! ([`serve`]) and the plant, controller, trajectory and recorder participants on threads,
//! over Zenoh on loopback. The distributed run is the lockstep's alone, with no process
//! boundary in between, so its digest must be the in-process runner's.

use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use skidsim_lockstep::access::{parse_participants, DEFAULT_PARTICIPANTS};
use skidsim_lockstep::drive::{drive, Stepper};
use skidsim_lockstep::master::MasterConfig;
use skidsim_lockstep::network::{Mode, NetworkOptions};
use skidsim_lockstep::participant::{Participant, Stop};
use skidsim_lockstep::poller::Driving;
use skidsim_lockstep::time_master::{serve, MasterRun, RunFiles};
use skidsim_model::sample::RunDigest;
use skidsim_model::scenario::Scenario;
use skidsim_protocol::keys::Keys;
use skidsim_protocol::wire::RunConfig;
use skidsim_services::recorder::{recorder_spec, Recorder};
use skidsim_services::service::{run_participant, spec, ServiceArgs, ServiceKind};

fn service_args(run: &str, endpoint: &str) -> ServiceArgs {
    ServiceArgs {
        run_id: run.into(),
        listen: vec!["tcp/127.0.0.1:0".into()],
        connect: vec![endpoint.into()],
        lowlatency: false,
        zenoh_config: None,
        credentials: None,
        join_timeout: 30.0,
        zenoh_mode: Mode::Peer,
    }
}

/// A service's participant on a thread of this process, as its binary runs it.
fn service<S: Stepper + Send + 'static>(
    args: &ServiceArgs,
    kind: &'static ServiceKind,
    prepare: fn(&mut Participant) -> Result<(), Stop>,
    make: fn(&Participant, &Scenario) -> S,
) -> JoinHandle<Result<(), Stop>> {
    let args = args.clone();
    std::thread::spawn(move || {
        let spec = spec(&args, kind.role.name(), kind.role, kind.inputs);
        run_participant(&args, spec, kind.driving, prepare, make)
    })
}

#[test]
fn a_run_of_threads_in_one_process_has_the_in_process_digest() {
    // The paper's scenario, 2 s of it, with a checkpoint every 0.5 s.
    let toml = format!(
        "checkpoint_every = 0.5\n{}",
        skidsim_test_support::shortened_text("paper.toml", 2.0)
    );
    let scenario = skidsim_scenario::parse(&toml).unwrap();
    let run = format!("one-process-{}", std::process::id());
    let port = skidsim_test_support::free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let items: Vec<&str> = DEFAULT_PARTICIPANTS.split(',').collect();
    let master = MasterRun {
        network: NetworkOptions {
            listen: vec![endpoint.clone()],
            ..NetworkOptions::default()
        },
        keys: Keys::new(&run).unwrap(),
        config: MasterConfig {
            run: RunConfig {
                scenario_toml: toml.clone(),
                events: scenario.events.clone(),
                steps: scenario.steps,
                window: 4096,
                force_from: None,
                checkpoint_every: scenario.checkpoint_every,
            },
            expected: parse_participants(&items).unwrap(),
            heartbeat_timeout_ms: 5000,
            stall_timeout_ms: 0,
            recovery_timeout_ms: 0,
            steps_per_ms: None,
        },
        dt: scenario.dt,
        saved: None,
        join_timeout: Duration::from_secs(30),
        files: RunFiles::default(),
    };
    let master = std::thread::spawn(move || serve(master));
    skidsim_test_support::wait_until_listening(port, Duration::from_secs(30));

    let args = service_args(&run, &endpoint);
    let services = [
        service(
            &args,
            &plant_service::KIND,
            plant_service::subscribe_force,
            plant_service::make,
        ),
        service(
            &args,
            &controller_service::KIND,
            |_| Ok(()),
            controller_service::make,
        ),
        service(
            &args,
            &trajectory_service::KIND,
            |_| Ok(()),
            trajectory_service::make,
        ),
    ];
    let digest = Arc::new(Mutex::new(RunDigest::new()));
    let recorded = digest.clone();
    let recorder = std::thread::spawn(move || {
        let spec = recorder_spec(Duration::from_secs(30));
        let p = Participant::join(&args.network(), &args.run_id, spec)?;
        let steps = p.config().steps;
        let scenario = skidsim_scenario::parse(&p.config().scenario_toml).unwrap();
        let recorder = Recorder::new(&scenario, move |s| recorded.lock().unwrap().add(s));
        drive(p, recorder, steps, Driving::OnThread)
    });

    recorder.join().unwrap().expect("the recorder's run");
    for s in services {
        s.join().unwrap().expect("a service's run");
    }
    assert_eq!(master.join().unwrap(), Ok(true), "the run completed");

    let digest = digest.lock().unwrap();
    assert_eq!(digest.samples(), scenario.steps);
    assert_eq!(
        digest.hex(),
        skidsim_test_support::in_process_digest(&scenario)
    );
}
