//! One input's sequence, followed across a loop's wake-ups: the one way a
//! consumer takes a numbered stream from a [`Source`]. Every sample it
//! gives comes with whether its publisher restarted (its numbers start
//! again, so the sequence does too) and how many numbers were skipped
//! before it (counted lost); a sample not newer than the last is counted
//! `not_newer` and not given. Nothing is dropped unaccounted.
//!
//! Two ways to take, as a consumer acts:
//! - [`SequencedInput::next`], every sample in order (a recorder, the
//!   encoder history);
//! - [`SequencedInput::drain`] then [`SequencedInput::freshest`], the
//!   control path's: only the newest of a wake-up's samples is acted on,
//!   the ones it overtook counted superseded.

use shared_types::stats::{SampleCounts, SequenceCheck, SequenceTracker, freshest};
use shared_types::wire::Sequenced;

use crate::link::{LinkError, Source};

/// A sample as a [`SequencedInput`] gave it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Taken<T> {
    /// The sample.
    pub sample: T,
    /// It came from a new publisher (the upstream restarted): its sequence
    /// starts here.
    pub restarted: bool,
    /// Numbers skipped just before it (already counted lost).
    pub lost: u64,
}

/// What an input's consumer keeps between wake-ups: the sequence it follows.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SequencedInput {
    seq: SequenceTracker,
}

impl SequencedInput {
    /// The next sample of `source` newer than the last one given; the gaps
    /// before it counted lost and the older ones `not_newer` in `counts`.
    /// None: nothing newer is waiting.
    pub fn next<T: Sequenced>(
        &mut self,
        source: &mut impl Source<T>,
        counts: &mut SampleCounts,
    ) -> Result<Option<Taken<T>>, LinkError> {
        while let Some(sample) = source.try_receive()? {
            let restarted = source.take_new_publishers() > 0;
            if restarted {
                self.restart();
            }
            match self.seq.check(sample.seq()) {
                SequenceCheck::NotNewer => counts.reject("not_newer"),
                SequenceCheck::InOrder { lost } => {
                    counts.lost += lost;
                    return Ok(Some(Taken {
                        sample,
                        restarted,
                        lost,
                    }));
                }
            }
        }
        Ok(None)
    }

    /// Every sample waiting in `source` into `drained` (cleared first,
    /// oldest first); whether a new publisher sent any of them, in which
    /// case the sequence starts again with them.
    pub fn drain<T>(
        &mut self,
        source: &mut impl Source<T>,
        drained: &mut Vec<T>,
    ) -> Result<bool, LinkError> {
        let restarted = drain(source, drained)?;
        if restarted {
            self.restart();
        }
        Ok(restarted)
    }

    /// The newest of `drained` to act on: the ones it overtook counted
    /// superseded, the gaps lost, the ones not newer than the last
    /// `not_newer`.
    pub fn freshest<T: Sequenced>(
        &mut self,
        drained: &[T],
        counts: &mut SampleCounts,
    ) -> Option<T> {
        freshest(drained, &mut self.seq, counts)
    }

    /// The publisher restarted: its numbers start again.
    pub fn restart(&mut self) {
        self.seq = SequenceTracker::default();
    }
}

/// Every sample waiting in `source` into `drained` (cleared first, oldest
/// first); whether a new publisher sent any of them. For a consumer whose
/// pure core follows the sequence itself, told of a restart by the shell.
pub fn drain<T>(source: &mut impl Source<T>, drained: &mut Vec<T>) -> Result<bool, LinkError> {
    drained.clear();
    while let Some(sample) = source.try_receive()? {
        drained.push(sample);
    }
    Ok(source.take_new_publishers() > 0)
}

/// Every sample waiting in `source`, in batches of one publisher each
/// (oldest first), each handed to `take` with whether its first sample
/// came from a new publisher. For a drive host, which keeps the setpoints'
/// order itself and must hear of a new commander (a restarted controller)
/// between the old one's last setpoint and the new one's first: told
/// before a batch that held both, it would refuse the new ones as not
/// newer than the old one's last. `drained` is the batch's buffer, kept
/// so no wake-up allocates once it has held the most.
pub fn drain_by_publisher<T, E: From<LinkError>>(
    source: &mut impl Source<T>,
    drained: &mut Vec<T>,
    mut take: impl FnMut(&[T], bool) -> Result<(), E>,
) -> Result<(), E> {
    drained.clear();
    let mut from_new_publisher = false;
    while let Some(sample) = source.try_receive()? {
        if source.take_new_publishers() > 0 {
            if !drained.is_empty() {
                take(drained, from_new_publisher)?;
                drained.clear();
            }
            from_new_publisher = true;
        }
        drained.push(sample);
    }
    if !drained.is_empty() {
        take(drained, from_new_publisher)?;
        drained.clear();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;

    use super::*;

    /// A numbered sample and nothing else.
    #[derive(Debug, Clone, Copy, PartialEq)]
    struct Numbered(u64);

    impl Sequenced for Numbered {
        fn seq(&self) -> u64 {
            self.0
        }
    }

    /// Samples, each with whether it came from a new publisher.
    #[derive(Default)]
    struct Script {
        waiting: VecDeque<(u64, bool)>,
        new_publishers: u64,
    }

    impl Source<Numbered> for Script {
        fn try_receive(&mut self) -> Result<Option<Numbered>, LinkError> {
            Ok(self.waiting.pop_front().map(|(seq, new)| {
                self.new_publishers += u64::from(new);
                Numbered(seq)
            }))
        }

        fn take_new_publishers(&mut self) -> u64 {
            std::mem::take(&mut self.new_publishers)
        }
    }

    fn script(samples: &[(u64, bool)]) -> Script {
        Script {
            waiting: samples.iter().copied().collect(),
            new_publishers: 0,
        }
    }

    #[test]
    fn every_sample_comes_in_order_with_its_gap_and_its_publishers_restart() {
        let mut source = script(&[(0, false), (1, false), (4, false), (3, false), (0, true)]);
        let mut input = SequencedInput::default();
        let mut counts = SampleCounts::default();
        let mut taken = Vec::new();
        while let Some(t) = input.next(&mut source, &mut counts).unwrap() {
            taken.push((t.sample.0, t.restarted, t.lost));
        }
        assert_eq!(
            taken,
            [(0, false, 0), (1, false, 0), (4, false, 2), (0, true, 0)]
        );
        assert_eq!(counts.lost, 2);
        assert_eq!(counts.rejected.get("not_newer"), Some(&1));
    }

    #[test]
    fn a_drive_hosts_batches_split_where_a_new_publisher_begins() {
        let mut source = script(&[(8, false), (9, false), (0, true), (1, false)]);
        let mut batches = Vec::new();
        drain_by_publisher(&mut source, &mut Vec::new(), |batch, new| {
            batches.push((batch.iter().map(|s| s.0).collect::<Vec<_>>(), new));
            Ok::<(), LinkError>(())
        })
        .unwrap();
        assert_eq!(batches, [(vec![8, 9], false), (vec![0, 1], true)]);
        // A wake-up that begins with the new publisher is one batch, told.
        let mut batches = Vec::new();
        drain_by_publisher(&mut script(&[(0, true)]), &mut Vec::new(), |batch, new| {
            batches.push((batch.len(), new));
            Ok::<(), LinkError>(())
        })
        .unwrap();
        assert_eq!(batches, [(1, true)]);
    }

    #[test]
    fn a_batch_from_a_restarted_publisher_starts_the_sequence_again() {
        let mut input = SequencedInput::default();
        let mut counts = SampleCounts::default();
        let mut drained = Vec::new();
        assert!(
            !input
                .drain(&mut script(&[(7, false), (8, false)]), &mut drained)
                .unwrap()
        );
        let newest = input.freshest(&drained, &mut counts).map(|s| s.0);
        assert_eq!(newest, Some(8));
        // Without the restart, 0 and 1 would be refused as not newer than 8.
        assert!(
            input
                .drain(&mut script(&[(0, true), (1, false)]), &mut drained)
                .unwrap()
        );
        let newest = input.freshest(&drained, &mut counts).map(|s| s.0);
        assert_eq!(newest, Some(1));
        assert_eq!(counts.superseded, 2);
        assert!(counts.rejected.is_empty(), "{counts:?}");
    }
}
