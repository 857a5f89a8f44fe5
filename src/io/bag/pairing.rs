//! Left and right frames paired by `header.stamp`. A frame waits for its
//! partner in a bounded window; the frames that cannot pair any more are
//! dropped and counted by reason, so that a recording's dropped frames cost
//! neither memory nor the run.

use std::collections::VecDeque;

use crate::io::pairing::View;

/// Why frames were dropped unpaired.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Dropped {
    /// Passed by a later pair: its partner never came.
    pub no_partner: usize,
    /// Pushed out of a full window.
    pub window_full: usize,
    /// Still waiting when the bag ended.
    pub at_end: usize,
}

impl Dropped {
    pub fn total(&self) -> usize {
        self.no_partner + self.window_full + self.at_end
    }
}

/// Frames of type `T` with their stamps in nanoseconds.
pub struct StampPairer<T> {
    max_skew: i64,
    window: usize,
    left: VecDeque<(i64, T)>,
    right: VecDeque<(i64, T)>,
    pub dropped: Dropped,
}

impl<T> StampPairer<T> {
    /// Pairs stamps at most `max_skew` ns apart, `window` frames waiting per side at most.
    pub fn new(max_skew: i64, window: usize) -> Self {
        StampPairer {
            max_skew,
            window: window.max(1),
            left: VecDeque::new(),
            right: VecDeque::new(),
            dropped: Dropped::default(),
        }
    }

    /// Adds a frame; gives the (left, right) pair it completes, if any,
    /// with the left frame's stamp.
    pub fn push(&mut self, view: View, stamp: i64, frame: T) -> Option<(i64, T, T)> {
        let max_skew = self.max_skew;
        let (mine, theirs) = match view {
            View::Left => (&mut self.left, &mut self.right),
            View::Right => (&mut self.right, &mut self.left),
        };
        let closest = theirs
            .iter()
            .enumerate()
            .map(|(i, (s, _))| (i, (s - stamp).abs()))
            .filter(|&(_, skew)| skew <= max_skew)
            .min_by_key(|&(_, skew)| skew)
            .map(|(i, _)| i);
        let Some(i) = closest else {
            mine.push_back((stamp, frame));
            if mine.len() > self.window {
                mine.pop_front();
                self.dropped.window_full += 1;
            }
            return None;
        };
        // The frames before the partner are older than it: they lost theirs.
        self.dropped.no_partner += i;
        theirs.drain(..i);
        let (their_stamp, partner) = theirs.pop_front().expect("the partner found");
        let passed = mine.iter().take_while(|(s, _)| *s < stamp).count();
        self.dropped.no_partner += passed;
        mine.drain(..passed);
        Some(match view {
            View::Left => (stamp, frame, partner),
            View::Right => (their_stamp, partner, frame),
        })
    }

    /// Counts the frames still waiting as dropped at the end.
    pub fn finish(&mut self) {
        self.dropped.at_end += self.left.len() + self.right.len();
        self.left.clear();
        self.right.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_pairs_and_dropped_frames() {
        let mut p = StampPairer::new(0, 4);
        assert_eq!(p.push(View::Left, 10, "l10"), None);
        assert_eq!(p.push(View::Right, 10, "r10"), Some((10, "l10", "r10")));
        assert_eq!(p.push(View::Left, 20, "l20"), None); // its right frame was dropped
        assert_eq!(p.push(View::Left, 30, "l30"), None);
        assert_eq!(p.push(View::Right, 30, "r30"), Some((30, "l30", "r30")));
        assert_eq!(p.dropped.no_partner, 1); // l20
        assert_eq!(p.push(View::Right, 40, "r40"), None);
        p.finish();
        assert_eq!(
            p.dropped,
            Dropped {
                no_partner: 1,
                window_full: 0,
                at_end: 1
            }
        );
    }

    #[test]
    fn skew_takes_the_closest_and_the_window_is_bounded() {
        let mut p = StampPairer::new(5, 2);
        assert_eq!(p.push(View::Right, 96, "r96"), None);
        assert_eq!(p.push(View::Right, 99, "r99"), None);
        assert_eq!(p.push(View::Left, 100, "l100"), Some((100, "l100", "r99")));
        assert_eq!(p.dropped.no_partner, 1); // r96
        for (s, name) in [(200, "l200"), (300, "l300"), (400, "l400")] {
            assert_eq!(p.push(View::Left, s, name), None);
        }
        assert_eq!(p.dropped.window_full, 1);
        assert_eq!(p.push(View::Right, 306, "r306"), None); // 6 ns off: too far
        assert_eq!(
            p.push(View::Right, 404, "r404"),
            Some((400, "l400", "r404"))
        );
        assert_eq!(p.dropped.total(), 1 + 1 + 2); // r96, l200, l300 and r306
    }
}
