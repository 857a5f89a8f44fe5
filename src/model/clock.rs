//! Wall time per stage of a forward pass ([`MCStereo::profile`](super::MCStereo::profile),
//! `mcstereo bench --stages`). The stages are named as the original's modules
//! are, so that `bench/torch_bench.py --stages` can report the same rows.

use std::time::{Duration, Instant};

use candle_core::Device;

use crate::error::Result;

/// Seconds per stage, in the order the stages first ran.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StageTimes {
    pub stages: Vec<(String, Duration)>,
}

impl StageTimes {
    /// The sum over every stage.
    pub fn total(&self) -> Duration {
        self.stages.iter().map(|(_, d)| *d).sum()
    }

    fn add(&mut self, stage: &str, time: Duration) {
        match self.stages.iter_mut().find(|(name, _)| name == stage) {
            Some((_, sum)) => *sum += time,
            None => self.stages.push((stage.to_owned(), time)),
        }
    }
}

/// Charges the time since the last lap to a stage. On a GPU it waits for the
/// queued work first, so that each stage is charged its own work.
pub(crate) struct Clock {
    device: Device,
    last: Instant,
    pub(crate) times: StageTimes,
}

impl Clock {
    pub(crate) fn start(device: &Device) -> Result<Self> {
        device.synchronize()?;
        Ok(Self {
            device: device.clone(),
            last: Instant::now(),
            times: StageTimes::default(),
        })
    }

    pub(crate) fn lap(&mut self, stage: &str) -> Result<()> {
        self.device.synchronize()?;
        let now = Instant::now();
        self.times.add(stage, now - self.last);
        self.last = now;
        Ok(())
    }
}

/// [`Clock::lap`] when a clock runs; nothing otherwise.
pub(crate) fn lap(clock: &mut Option<&mut Clock>, stage: &str) -> Result<()> {
    match clock {
        Some(clock) => clock.lap(stage),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn laps_add_up_per_stage_in_first_seen_order() {
        let mut clock = Clock::start(&Device::Cpu).unwrap();
        for stage in ["a", "b", "a"] {
            std::thread::sleep(Duration::from_millis(2));
            clock.lap(stage).unwrap();
        }
        let names: Vec<&str> = clock.times.stages.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["a", "b"]);
        assert!(clock.times.stages[0].1 >= Duration::from_millis(4));
        assert_eq!(
            clock.times.total(),
            clock.times.stages[0].1 + clock.times.stages[1].1
        );
    }
}
