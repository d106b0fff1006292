//! A run's master messages seen from outside the lockstep: what a supervisor that takes no part
//! in the run (`skidsim run --no-record`) needs to restart lost participants and to learn how
//! the run ended.

use std::sync::mpsc::Sender;

use skidsim_protocol::keys::{Keys, MASTER_NAME};
use skidsim_protocol::seal::unsealed;
use skidsim_protocol::wire::{decode, MasterMessage};
use zenoh::pubsub::Subscriber;
use zenoh::{Session, Wait};

use crate::network::NetworkOptions;

/// A subscription to a run's grant key, closed when dropped.
pub struct MasterWatch {
    _subscriber: Subscriber<()>,
    _session: Session,
}

impl MasterWatch {
    /// Hands `tx` the time-master's notices of lost participants and of the run's end
    /// (`Recovering`, `Finished`, `Abort`); grants, barriers and restores are left out.
    pub fn open(
        network: &NetworkOptions,
        keys: &Keys,
        tx: Sender<MasterMessage>,
    ) -> Result<MasterWatch, String> {
        let config = network.zenoh_config().map_err(|e| e.to_string())?;
        let session = zenoh::open(config).wait().map_err(|e| e.to_string())?;
        let run = keys.run().to_string();
        let subscriber = session
            .declare_subscriber(keys.grant())
            .callback(move |s| {
                // Unverified (the watch holds no key): a forged notice can at most make the
                // supervisor restart a service, which the run recovers from.
                let frame = s.payload().to_bytes();
                let decoded = unsealed(&frame).and_then(|m| decode::<MasterMessage>(m, &run));
                if let Ok((header, message)) = decoded {
                    let notice = matches!(
                        message,
                        MasterMessage::Recovering(_)
                            | MasterMessage::Finished(_)
                            | MasterMessage::Abort(_)
                    );
                    if notice && header.source == MASTER_NAME {
                        let _ = tx.send(message);
                    }
                }
            })
            .wait()
            .map_err(|e| e.to_string())?;
        Ok(MasterWatch {
            _subscriber: subscriber,
            _session: session,
        })
    }
}
