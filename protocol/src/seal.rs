//! Message authentication (docs/security.md, "Samples bound to who joined"): every message a
//! participant or the time-master sends is sealed with an HMAC-SHA256 tag under the sender's
//! key, appended to the encoded message, so that it covers the header (run, source, step, epoch)
//! and the body.
//!
//! Zenoh tells a subscriber nothing it can trust about who sent a sample (its source info is
//! what the sender wrote), so the binding is by key: the time-master gives each instance that
//! joins a fresh key in its (private) join reply, and hands every participant the keys of the
//! instances in the run at the readiness barrier. A sample made by anyone else, or by a
//! replaced instance, or replayed from another run, fails its tag.

use ring::hmac;

use crate::wire::{decode_header_ref, WireError};

/// Bytes of a key.
pub const KEY_BYTES: usize = 32;

/// Bytes of the tag after every sealed message (a whole HMAC-SHA256).
pub const TAG_BYTES: usize = 32;

/// A key's bytes, as they travel in join and ready replies.
pub type KeyBytes = [u8; KEY_BYTES];

/// A key, prepared for sealing and opening.
#[derive(Clone, Debug)]
pub struct SealKey(hmac::Key);

impl SealKey {
    pub fn new(bytes: &KeyBytes) -> SealKey {
        SealKey(hmac::Key::new(hmac::HMAC_SHA256, bytes))
    }

    /// Appends the tag of `message` to it.
    pub fn seal(&self, mut message: Vec<u8>) -> Vec<u8> {
        let tag = hmac::sign(&self.0, &message);
        message.extend_from_slice(tag.as_ref());
        message
    }

    /// The message of a sealed `frame`, if its tag is this key's.
    pub fn open<'a>(&self, frame: &'a [u8]) -> Result<&'a [u8], WireError> {
        let (message, tag) = split(frame)?;
        hmac::verify(&self.0, message, tag).map_err(|_| WireError::Unauthenticated)?;
        Ok(message)
    }
}

/// The message of a sealed `frame` whose key is its claimed sender's: the header is read from
/// the unverified message to find `key_of(source)`, then the tag is checked with that key.
pub fn open_from<'a>(
    frame: &'a [u8],
    run: &str,
    key_of: impl FnOnce(&str) -> Option<SealKey>,
) -> Result<&'a [u8], WireError> {
    let (header, _) = decode_header_ref(unsealed(frame)?, run)?;
    let key =
        key_of(header.source).ok_or_else(|| WireError::UnknownSender(header.source.to_string()))?;
    key.open(frame)
}

/// A fresh random key, from the operating system's generator.
pub fn random_key() -> KeyBytes {
    let mut key = [0u8; KEY_BYTES];
    ring::rand::SecureRandom::fill(&ring::rand::SystemRandom::new(), &mut key)
        .expect("the operating system's random generator failed");
    key
}

/// The message of a sealed `frame`, unverified: for a reader that holds no key (an observer,
/// which trusts the network it reads).
pub fn unsealed(frame: &[u8]) -> Result<&[u8], WireError> {
    split(frame).map(|(message, _)| message)
}

fn split(frame: &[u8]) -> Result<(&[u8], &[u8]), WireError> {
    if frame.len() < TAG_BYTES {
        return Err(WireError::Malformed(format!(
            "{} bytes, shorter than a message's tag ({TAG_BYTES} bytes)",
            frame.len()
        )));
    }
    Ok(frame.split_at(frame.len() - TAG_BYTES))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sealed_message_opens_with_its_key_only() {
        let key = SealKey::new(&random_key());
        let other = SealKey::new(&random_key());
        let frame = key.seal(b"step 42".to_vec());
        assert_eq!(key.open(&frame).unwrap(), b"step 42");
        assert_eq!(unsealed(&frame).unwrap(), b"step 42");
        assert_eq!(other.open(&frame), Err(WireError::Unauthenticated));
        let mut flipped = frame.clone();
        flipped[3] ^= 1;
        assert_eq!(key.open(&flipped), Err(WireError::Unauthenticated));
        assert!(matches!(
            key.open(&frame[..5]),
            Err(WireError::Malformed(_))
        ));
    }
}
