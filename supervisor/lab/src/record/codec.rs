//! The one place bincode is named: how a frame's payload becomes bytes and back.
//!
//! bincode 2's standard configuration (little endian, variable-length integers; an f64 is
//! its 8 bytes, so values read back bit for bit), with a decode limit of one frame.

use serde::Serialize;
use serde::de::DeserializeOwned;

/// The largest payload a frame may carry, bytes (a tick of 64 agents is about 10 KiB).
pub const MAX_PAYLOAD_BYTES: usize = 16 << 20;

fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_PAYLOAD_BYTES>()
}

/// Why a payload could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    /// The value could not be encoded.
    #[error("encoding: {0}")]
    Encode(String),
    /// The bytes are not a value of the expected type.
    #[error("decoding: {0}")]
    Decode(String),
}

/// Encodes `value`.
pub fn encode<T: Serialize>(value: &T) -> Result<Vec<u8>, CodecError> {
    bincode::serde::encode_to_vec(value, config()).map_err(|e| CodecError::Encode(e.to_string()))
}

/// Decodes a whole payload; trailing bytes are an error.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CodecError> {
    let (value, used) =
        bincode::serde::decode_from_slice(bytes, config()).map_err(|e| CodecError::Decode(e.to_string()))?;
    if used != bytes.len() {
        return Err(CodecError::Decode(format!("{} trailing bytes", bytes.len() - used)));
    }
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_survive_the_round_trip_bit_for_bit() {
        let v = (0.1f64, -0.0f64, f64::MIN_POSITIVE, vec![1u64, u64::MAX], Some("x".to_string()));
        let back: (f64, f64, f64, Vec<u64>, Option<String>) = decode(&encode(&v).unwrap()).unwrap();
        assert_eq!(v.0.to_bits(), back.0.to_bits());
        assert_eq!(v.1.to_bits(), back.1.to_bits());
        assert_eq!(v, back);
    }

    #[test]
    fn trailing_bytes_are_an_error() {
        let mut b = encode(&7u32).unwrap();
        b.push(0);
        assert!(decode::<u32>(&b).is_err());
    }
}
