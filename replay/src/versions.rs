//! Which policy versions the server believes.
//!
//! Every sample request carries the learner's published version, and lag eviction removes all
//! data more than `max_policy_lag` versions behind it: one request claiming `u64::MAX` (a stray
//! publisher, a corrupted message) would empty the whole store. Chunks carry versions too, and a
//! chunk claiming one far ahead would make such a request look plausible.
//!
//! A version is plausible when it is at most [`MAX_VERSION_LEAD`] above the *anchor*, the larger of
//! the learner's last believed version and the newest version stored. Going down is always
//! plausible: a learner resumed from an older checkpoint publishes lower versions (lags saturate at
//! 0, so that evicts nothing). With no anchor (nothing stored, no request believed yet) every
//! version is plausible: the first message cannot be judged, and it has nothing to evict.
//!
//! *Why this lead.* The learner makes one request per update and its published version rises by
//! `learner.broadcast_every` per broadcast, so it moves by at most that much between two requests;
//! actors act with published weights, so chunks trail it. 2^16 versions is beyond any broadcast
//! cadence, and beyond 9 hours of updates (at 2 a second) of a learner that outran its actors.
//! The check stops absurd claims, not a peer that knows the protocol: any version up to the lead
//! evicts everything older, as a real learner's would. A versioning scheme that jumps (an epoch in
//! the high bits) must stay within the lead of the versions it follows.

use thiserror::Error;

/// How far above the anchor a claimed version may be.
pub const MAX_VERSION_LEAD: u64 = 1 << 16;

/// A version too far ahead of everything the server has seen.
#[derive(Debug, Error, Clone, Copy, PartialEq, Eq)]
#[error(
    "policy version {version} is implausible: more than {MAX_VERSION_LEAD} above {anchor}, the newest the server has seen"
)]
pub struct ImplausibleVersion {
    pub version: u64,
    pub anchor: u64,
}

impl ImplausibleVersion {
    /// The label of `*_rejected_total{cause}`.
    pub const CAUSE: &'static str = "implausible_version";
}

/// The anchor of a server that believes `learner` (its last accepted request) and stores data up
/// to version `stored`.
pub fn anchor(learner: Option<u64>, stored: Option<u64>) -> Option<u64> {
    learner.max(stored)
}

/// Refuses `version` when it leads `anchor` by more than [`MAX_VERSION_LEAD`].
pub fn check(anchor: Option<u64>, version: u64) -> Result<(), ImplausibleVersion> {
    match anchor {
        Some(a) if version > a.saturating_add(MAX_VERSION_LEAD) => {
            Err(ImplausibleVersion { version, anchor: a })
        }
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leads_beyond_the_bound_are_refused_going_down_never() {
        let a = anchor(Some(10), Some(7));
        assert_eq!(a, Some(10));
        check(a, 10 + MAX_VERSION_LEAD).unwrap();
        assert_eq!(
            check(a, 11 + MAX_VERSION_LEAD),
            Err(ImplausibleVersion {
                version: 11 + MAX_VERSION_LEAD,
                anchor: 10
            })
        );
        assert!(check(a, u64::MAX).is_err());
        // A resumed learner's lower version, and anything without an anchor.
        check(a, 0).unwrap();
        check(None, u64::MAX).unwrap();
        assert_eq!(anchor(None, Some(3)), Some(3));
        assert_eq!(anchor(None, None), None);
        // An anchor near the top does not wrap into refusing everything.
        check(Some(u64::MAX - 1), u64::MAX).unwrap();
    }
}
