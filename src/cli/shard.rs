//! `--shard I/N`: one of N disjoint parts of a sorted list of pairs, for
//! running a dataset as N independent jobs (a Slurm array, a Kubernetes
//! Indexed Job) whose parts together are the whole list.

use std::str::FromStr;

/// Part `index` (from 0) of `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let parse = |t: &str| t.trim().parse::<usize>().ok();
        let (index, count) = s
            .split_once('/')
            .and_then(|(i, n)| Some((parse(i)?, parse(n)?)))
            .ok_or_else(|| format!("'{s}' is not I/N (e.g. 0/4)"))?;
        if count == 0 {
            return Err(format!("'{s}': the shard count N must be at least 1"));
        }
        if index >= count {
            return Err(format!(
                "'{s}': the shard index I counts from 0 and must be below N = {count}"
            ));
        }
        Ok(Shard { index, count })
    }
}

impl Shard {
    /// The items of this shard with their positions in the whole list: every
    /// `count`-th from `index` on (round robin, so neighbours in the list,
    /// often of one size, spread over the shards).
    pub fn select<T>(&self, items: Vec<T>) -> Vec<(usize, T)> {
        items
            .into_iter()
            .enumerate()
            .filter(|(i, _)| i % self.count == self.index)
            .collect()
    }
}

/// All items with their positions when no shard is given.
pub fn select<T>(shard: Option<Shard>, items: Vec<T>) -> Vec<(usize, T)> {
    match shard {
        Some(s) => s.select(items),
        None => items.into_iter().enumerate().collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_refuses() {
        assert_eq!("1/3".parse(), Ok(Shard { index: 1, count: 3 }));
        for bad in ["2/2", "0/0", "1", "a/b", "-1/2", "1/2/3"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }

    #[test]
    fn shards_are_disjoint_and_cover_the_list() {
        for count in 1..6 {
            let mut seen: Vec<usize> = (0..count)
                .flat_map(|index| Shard { index, count }.select((0..11).collect()))
                .map(|(position, item)| {
                    assert_eq!(position, item);
                    item
                })
                .collect();
            seen.sort();
            assert_eq!(seen, (0..11).collect::<Vec<_>>());
        }
    }
}
