//! Large numeric arrays as raw little-endian bytes inside the serde encoding.
//!
//! Serde writes a `Vec<f32>` element by element and reads it back through a visitor
//! call per element, which caps model loading at a few hundred MB/s (and bincode's
//! varints store an i16 above 250 in 3 bytes). The big arrays of a model (means,
//! components, PRT maps) use `#[serde(with = "crate::raw::f32s")]` (or `i16s`) instead:
//! one byte string, copied in one pass.

/// A module `$name` with serde `serialize`/`deserialize` of `Vec<$t>` as one
/// little-endian byte string of `$n` bytes per value.
macro_rules! raw_vec {
    ($name:ident, $t:ty, $n:literal) => {
        #[doc = concat!("`Vec<", stringify!($t), ">` as one little-endian byte string.")]
        pub mod $name {
            use serde::de::{Error, Visitor};
            use serde::{Deserializer, Serializer};
            use std::fmt;

            pub fn serialize<S: Serializer>(values: &[$t], serializer: S) -> Result<S::Ok, S::Error> {
                let mut bytes = Vec::with_capacity(values.len() * $n);
                for v in values {
                    bytes.extend_from_slice(&v.to_le_bytes());
                }
                serializer.serialize_bytes(&bytes)
            }

            pub fn deserialize<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Vec<$t>, D::Error> {
                deserializer.deserialize_bytes(RawBytes)
            }

            struct RawBytes;

            impl<'de> Visitor<'de> for RawBytes {
                type Value = Vec<$t>;

                fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                    f.write_str(concat!("a byte string holding little-endian ", stringify!($t), " values"))
                }

                fn visit_bytes<E: Error>(self, bytes: &[u8]) -> Result<Vec<$t>, E> {
                    if !bytes.len().is_multiple_of($n) {
                        return Err(E::custom(format!(
                            concat!("{} bytes is not a whole number of ", stringify!($t), " values"),
                            bytes.len()
                        )));
                    }
                    let mut v = [0u8; $n];
                    Ok(bytes
                        .chunks_exact($n)
                        .map(|c| {
                            v.copy_from_slice(c);
                            <$t>::from_le_bytes(v)
                        })
                        .collect())
                }

                fn visit_borrowed_bytes<E: Error>(self, bytes: &'de [u8]) -> Result<Vec<$t>, E> {
                    self.visit_bytes(bytes)
                }

                fn visit_byte_buf<E: Error>(self, bytes: Vec<u8>) -> Result<Vec<$t>, E> {
                    self.visit_bytes(&bytes)
                }
            }
        }
    };
}

raw_vec!(f32s, f32, 4);
raw_vec!(i16s, i16, 2);
raw_vec!(i8s, i8, 1);
raw_vec!(u8s, u8, 1);

#[cfg(test)]
mod tests {
    #[derive(serde::Serialize, serde::Deserialize, PartialEq, Debug)]
    struct Holder {
        #[serde(with = "super::f32s")]
        values: Vec<f32>,
        #[serde(with = "super::i16s")]
        small: Vec<i16>,
    }

    #[test]
    fn values_round_trip_bit_exactly_through_bincode() {
        let h = Holder {
            values: vec![0.0, -1.5, f32::MIN_POSITIVE, 3.25e7, f32::NAN],
            small: vec![0, -1, 300, i16::MIN, i16::MAX],
        };
        let config = bincode::config::standard();
        let bytes = bincode::serde::encode_to_vec(&h, config).unwrap();
        // Length prefixes plus 4 bytes per f32 and 2 per i16: no varints.
        assert_eq!(bytes.len(), 1 + 5 * 4 + 1 + 5 * 2);
        let (back, _): (Holder, usize) = bincode::serde::decode_from_slice(&bytes, config).unwrap();
        assert_eq!(back.values.len(), 5);
        for (a, b) in back.values.iter().zip(&h.values) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
        assert_eq!(back.small, h.small);
        // A byte string of odd length is not i16 values.
        let odd = bincode::serde::encode_to_vec(Bytes(&[1, 2, 3]), config).unwrap();
        assert!(bincode::serde::decode_from_slice::<Small, _>(&odd, config).is_err());
    }

    #[derive(serde::Deserialize)]
    struct Small {
        #[serde(with = "super::i16s")]
        _v: Vec<i16>,
    }

    struct Bytes<'a>(&'a [u8]);
    impl serde::Serialize for Bytes<'_> {
        fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            s.serialize_bytes(self.0)
        }
    }
}
