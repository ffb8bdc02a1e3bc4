//! The one error of the iceoryx2 side, in its own file so the seam
//! ([`crate::link`]) can carry it without importing the services that make it.

use std::fmt::Debug;

/// An iceoryx2 failure, with what was being done.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2: {what}: {detail}")]
pub struct TransportError {
    /// What failed, e.g. `open service needle-bridge/markers`.
    pub what: String,
    /// iceoryx2's error.
    pub detail: String,
}

/// Maps an iceoryx2 error to a [`TransportError`]; `what` is only called on
/// failure, so the per-sample calls format (and allocate) nothing.
pub(crate) fn fail<E: Debug>(what: impl FnOnce() -> String) -> impl FnOnce(E) -> TransportError {
    move |e| TransportError {
        what: what(),
        detail: format!("{e:?}"),
    }
}
