//! A raw Zenoh round trip with the run's settings (same endpoints, Block, express): the bound a
//! lockstep step cannot beat, as one step costs one plant↔controller round trip. The ping puts
//! the state key and the pong the control key, as the plant and the controller do, so that a
//! secured round trip (the plant's and the controller's credentials) passes the same access
//! control as the loop.

use std::time::{Duration, Instant};

use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crate::network::NetworkOptions;
use crate::poller::Driving;
use skidsim_protocol::keys::Keys;
use skidsim_protocol::wire::Topic;

fn open(network: &NetworkOptions) -> Result<Session, String> {
    let config = network.zenoh_config().map_err(|e| e.to_string())?;
    zenoh::open(config).wait().map_err(|e| e.to_string())
}

/// Echoes every ping back as a pong until an empty ping says stop, from the thread the loop's
/// participants step on with this transport ([`Driving::on_transport`]): from the callback that
/// delivers the ping (as Zenoh's `z_pong` does), or, on the low-latency transport, from a thread
/// that receives it.
pub fn pong(network: &NetworkOptions, keys: &Keys) -> Result<(), String> {
    let session = open(network)?;
    let publisher = session
        .declare_publisher(keys.data(Topic::Control))
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| e.to_string())?;
    // Ok(false) at the stop.
    let answer = move |sample: Sample| -> Result<bool, String> {
        if sample.payload().is_empty() {
            return Ok(false);
        }
        publisher
            .put(sample.payload().clone())
            .wait()
            .map(|()| true)
            .map_err(|e| e.to_string())
    };
    let pings = session.declare_subscriber(keys.data(Topic::State));
    let ended = match Driving::OnArrival.on_transport(network.lowlatency) {
        Driving::OnArrival => {
            let (end, ended) = std::sync::mpsc::channel();
            let _pings = pings
                .callback(move |sample| match answer(sample) {
                    Ok(true) => {}
                    done => {
                        let _ = end.send(done.map(drop));
                    }
                })
                .wait()
                .map_err(|e| e.to_string())?;
            ended.recv().map_err(|e| e.to_string())?
        }
        Driving::OnThread => {
            let pings = pings.wait().map_err(|e| e.to_string())?;
            loop {
                match pings.recv().map_err(|e| e.to_string()).and_then(&answer) {
                    Ok(true) => {}
                    done => break done.map(drop),
                }
            }
        }
    };
    let _ = session.close().wait();
    ended
}

/// Sends `warmup + count` pings of `size` (> 0) bytes, one at a time, and returns the `count`
/// measured round trips; then tells the pong side to stop. Pings are repeated until the first
/// pong arrives, as the route to the pong side appears only after discovery.
pub fn ping(
    network: &NetworkOptions,
    keys: &Keys,
    size: usize,
    warmup: usize,
    count: usize,
) -> Result<Vec<Duration>, String> {
    let session = open(network)?;
    let pong = session
        .declare_subscriber(keys.data(Topic::Control))
        .wait()
        .map_err(|e| e.to_string())?;
    let publisher = session
        .declare_publisher(keys.data(Topic::State))
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| e.to_string())?;
    let payload = vec![1u8; size.max(1)];
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        publisher
            .put(payload.clone())
            .wait()
            .map_err(|e| e.to_string())?;
        if pong
            .recv_timeout(Duration::from_millis(50))
            .map_err(|e| e.to_string())?
            .is_some()
        {
            break;
        }
        if Instant::now() > deadline {
            return Err("no pong within 30 s".into());
        }
    }
    // Pongs of discovery pings still in flight would offset every measurement by one.
    while pong
        .recv_timeout(Duration::from_millis(100))
        .map_err(|e| e.to_string())?
        .is_some()
    {}
    let mut rtts = Vec::with_capacity(count);
    for i in 0..warmup + count {
        let t = Instant::now();
        publisher
            .put(payload.clone())
            .wait()
            .map_err(|e| e.to_string())?;
        let answer = pong
            .recv_timeout(Duration::from_secs(2))
            .map_err(|e| e.to_string())?;
        if answer.is_none() {
            return Err(format!("round trip {i} got no pong within 2 s"));
        }
        if i >= warmup {
            rtts.push(t.elapsed());
        }
    }
    publisher
        .put(Vec::<u8>::new())
        .wait()
        .map_err(|e| e.to_string())?;
    let _ = session.close().wait();
    Ok(rtts)
}
