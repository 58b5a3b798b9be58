//! `[camera] settle_frames`: which frames after a delay change are discarded.

use serde::Deserialize;

/// `[camera] settle_frames`: `"auto"` or a count of frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SettleFrames {
    Auto,
    Count(usize),
}

impl<'de> Deserialize<'de> for SettleFrames {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = SettleFrames;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("\"auto\" or a number of frames, 0 to 16")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<SettleFrames, E> {
                if v == "auto" {
                    Ok(SettleFrames::Auto)
                } else {
                    Err(E::invalid_value(serde::de::Unexpected::Str(v), &self))
                }
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<SettleFrames, E> {
                usize::try_from(v)
                    .map(SettleFrames::Count)
                    .map_err(|_| E::invalid_value(serde::de::Unexpected::Signed(v), &self))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<SettleFrames, E> {
                Ok(SettleFrames::Count(v as usize))
            }
        }
        d.deserialize_any(V)
    }
}
