//! The payloads the processes exchange over shared memory (design §6).
//!
//! Every payload is `#[repr(C)]`, fixed-size and pointer-free, so iceoryx2 can
//! hand it across processes without copying or serialising. Each carries the
//! source sample's `seq` and every hop's `CLOCK_MONOTONIC` time so far, so the
//! process at the end of a hop measures it with a subtraction. Statuses travel
//! as `u32` codes; the enums here name them. The conversions to and from
//! nalgebra live here too, so that each is written once, at this edge; the
//! feed file's rows map to these payloads in `formats` (`FeedSample::to_wire`).

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};

use crate::MAX_MARKERS;

mod drives;
mod navigation;
mod tracking;

pub use drives::*;
pub use navigation::*;
pub use tracking::*;

/// A payload numbered by its publisher, one more per sample: what a
/// consumer follows to count what it lost, and to refuse a sample that
/// steps back. A publisher that restarts numbers from 0 again.
pub trait Sequenced: Copy {
    /// The publisher's number of this sample.
    fn seq(&self) -> u64;
}

macro_rules! sequenced {
    ($($payload:ty),*) => {$(
        impl Sequenced for $payload {
            fn seq(&self) -> u64 {
                self.seq
            }
        }
    )*};
}

sequenced!(MarkerSample, PoseEstimate, JointState, JointSetpoint);

/// `text` null-padded into `N` bytes, cut at a character boundary.
fn text_field<const N: usize>(text: &str) -> [u8; N] {
    let mut bytes = [0u8; N];
    let mut end = text.len().min(N);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    bytes[..end].copy_from_slice(&text.as_bytes()[..end]);
    bytes
}

/// The text of a null-padded field (invalid UTF-8 replaced).
fn field_text(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

#[cfg(test)]
mod tests;
