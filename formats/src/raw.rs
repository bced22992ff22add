//! Large float arrays as raw little-endian bytes inside the serde encoding.
//!
//! Serde writes a `Vec<f32>` element by element and reads it back through a visitor
//! call per element, which caps model loading at a few hundred MB/s. The big arrays
//! of a model (means, components, PRT maps) use `#[serde(with = "crate::raw::f32s")]`
//! instead: one byte string, copied in one pass.

/// `Vec<f32>` as one little-endian byte string.
pub mod f32s {
    use serde::de::{Error, Visitor};
    use serde::{Deserializer, Serializer};
    use std::fmt;

    pub fn serialize<S: Serializer>(values: &[f32], serializer: S) -> Result<S::Ok, S::Error> {
        let mut bytes = Vec::with_capacity(values.len() * 4);
        for v in values {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        serializer.serialize_bytes(&bytes)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Vec<f32>, D::Error> {
        deserializer.deserialize_bytes(FloatBytes)
    }

    struct FloatBytes;

    impl<'de> Visitor<'de> for FloatBytes {
        type Value = Vec<f32>;

        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("a byte string holding little-endian f32 values")
        }

        fn visit_bytes<E: Error>(self, bytes: &[u8]) -> Result<Vec<f32>, E> {
            if !bytes.len().is_multiple_of(4) {
                return Err(E::custom(format!("{} bytes is not a whole number of f32 values", bytes.len())));
            }
            Ok(bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
        }

        fn visit_borrowed_bytes<E: Error>(self, bytes: &'de [u8]) -> Result<Vec<f32>, E> {
            self.visit_bytes(bytes)
        }

        fn visit_byte_buf<E: Error>(self, bytes: Vec<u8>) -> Result<Vec<f32>, E> {
            self.visit_bytes(&bytes)
        }
    }
}

#[cfg(test)]
mod tests {
    #[derive(serde::Serialize, serde::Deserialize, PartialEq, Debug)]
    struct Holder {
        #[serde(with = "super::f32s")]
        values: Vec<f32>,
    }

    #[test]
    fn floats_round_trip_bit_exactly_through_bincode() {
        let h = Holder { values: vec![0.0, -1.5, f32::MIN_POSITIVE, 3.25e7, f32::NAN] };
        let config = bincode::config::standard();
        let bytes = bincode::serde::encode_to_vec(&h, config).unwrap();
        let (back, _): (Holder, usize) = bincode::serde::decode_from_slice(&bytes, config).unwrap();
        assert_eq!(back.values.len(), 5);
        for (a, b) in back.values.iter().zip(&h.values) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
    }
}
