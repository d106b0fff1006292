//! A participant's snapshot at a checkpoint: its state in the wire's one codec ([`encode_body`],
//! [`decode_value`]), so a snapshot that comes back from the time-master (or from a saved run) is
//! decoded with the same limits and checks as any message.

use serde::{de::DeserializeOwned, Serialize};

use crate::wire::{decode_value, encode_body};

/// Encodes a participant's state for a checkpoint.
pub fn encode_snapshot<T: Serialize>(state: &T) -> Vec<u8> {
    encode_body(state)
}

/// Decodes a snapshot of [`encode_snapshot`]; it comes from the network, so it may be anything.
pub fn decode_snapshot<T: DeserializeOwned + Serialize>(bytes: &[u8]) -> Result<T, String> {
    decode_value(bytes).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_snapshot_decodes_to_what_was_encoded_and_refuses_trailing_bytes() {
        let state = (42u64, vec![1.5f64, -0.25], String::from("plant"));
        let bytes = encode_snapshot(&state);
        assert_eq!(
            decode_snapshot::<(u64, Vec<f64>, String)>(&bytes),
            Ok(state)
        );
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(decode_snapshot::<(u64, Vec<f64>, String)>(&longer).is_err());
    }
}
