//! A raw Zenoh round trip with the run's settings (same endpoints, Block, express): the bound a
//! lockstep step cannot beat, as one step costs one plant↔controller round trip. The ping puts
//! the state key and the pong the control key, as the plant and the controller do, so that a
//! secured round trip (the plant's and the controller's credentials) passes the same access
//! control as the loop.

use std::time::{Duration, Instant};

use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

use crate::keys::Keys;
use crate::network::NetworkOptions;
use crate::wire::Topic;

fn open(network: &NetworkOptions) -> Result<Session, String> {
    let config = network.zenoh_config().map_err(|e| e.to_string())?;
    zenoh::open(config).wait().map_err(|e| e.to_string())
}

/// Echoes every ping back as a pong, from the callback that delivers it (as Zenoh's `z_pong`
/// does, and as the loop's participants step), until an empty ping says stop.
pub fn pong(network: &NetworkOptions, keys: &Keys) -> Result<(), String> {
    let session = open(network)?;
    let publisher = session
        .declare_publisher(keys.data(Topic::Control))
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| e.to_string())?;
    let (stop, stopped) = std::sync::mpsc::channel();
    let _ping = session
        .declare_subscriber(keys.data(Topic::State))
        .callback(move |sample| {
            let answered = if sample.payload().is_empty() {
                Err("stop".to_string())
            } else {
                publisher
                    .put(sample.payload().clone())
                    .wait()
                    .map_err(|e| e.to_string())
            };
            if let Err(why) = answered {
                let _ = stop.send(why);
            }
        })
        .wait()
        .map_err(|e| e.to_string())?;
    let why = stopped.recv().map_err(|e| e.to_string())?;
    let _ = session.close().wait();
    match why.as_str() {
        "stop" => Ok(()),
        _ => Err(why),
    }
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
