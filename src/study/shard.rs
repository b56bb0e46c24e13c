//! Shards: shard k of n runs a contiguous index range of the study's variants, balanced over
//! the variants that pass the constraints.

use super::*;

/// Shard `index` of `count` (0-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Default for Shard {
    fn default() -> Self {
        Shard { index: 0, count: 1 }
    }
}

impl Shard {
    /// "K/N" (0 <= K < N), "env" (K and N from the environment) or "env/N" (K from it):
    /// K = SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN (0 when unset), else JOB_COMPLETION_INDEX
    /// (Kubernetes Indexed Job); N = SLURM_ARRAY_TASK_COUNT, else HEVSWEEP_SHARD_COUNT.
    pub fn parse(s: &str) -> Result<Shard> {
        Shard::parse_with(s, &|k| std::env::var(k).ok())
    }

    /// [`Shard::parse`] with the environment given as a lookup (for tests).
    pub fn parse_with(s: &str, env: &dyn Fn(&str) -> Option<String>) -> Result<Shard> {
        let usage = |m: String| Error::Usage(format!("--shard {s}: {m}"));
        let num = |name: &str, v: &str| -> Result<usize> {
            v.trim()
                .parse::<usize>()
                .map_err(|_| usage(format!("{name} must be a whole number >= 0, got \"{v}\"")))
        };
        let (k_txt, n_txt) = match s.split_once('/') {
            Some((k, n)) => (k.trim(), Some(n.trim())),
            None => (s.trim(), None),
        };
        let index = if k_txt == "env" {
            if let Some(id) = env("SLURM_ARRAY_TASK_ID") {
                let id = num("SLURM_ARRAY_TASK_ID", &id)?;
                let min = match env("SLURM_ARRAY_TASK_MIN") {
                    Some(m) => num("SLURM_ARRAY_TASK_MIN", &m)?,
                    None => 0,
                };
                id.checked_sub(min).ok_or_else(|| {
                    usage("SLURM_ARRAY_TASK_ID is below SLURM_ARRAY_TASK_MIN".into())
                })?
            } else if let Some(id) = env("JOB_COMPLETION_INDEX") {
                num("JOB_COMPLETION_INDEX", &id)?
            } else {
                return Err(usage(
                    "neither SLURM_ARRAY_TASK_ID nor JOB_COMPLETION_INDEX is set".into(),
                ));
            }
        } else {
            num("the shard index", k_txt)?
        };
        let count = match n_txt {
            Some(n) => num("the shard count", n)?,
            None if k_txt == "env" => {
                if let Some(n) = env("SLURM_ARRAY_TASK_COUNT") {
                    num("SLURM_ARRAY_TASK_COUNT", &n)?
                } else if let Some(n) = env("HEVSWEEP_SHARD_COUNT") {
                    num("HEVSWEEP_SHARD_COUNT", &n)?
                } else {
                    return Err(usage(
                        "no shard count: set SLURM_ARRAY_TASK_COUNT or HEVSWEEP_SHARD_COUNT, or write env/N".into(),
                    ));
                }
            }
            None => return Err(usage("expected K/N, env or env/N".into())),
        };
        if count == 0 {
            return Err(usage("the shard count must be >= 1".into()));
        }
        if index >= count {
            return Err(usage(format!(
                "shard index {index} must be below the count {count} (shards are numbered from 0)"
            )));
        }
        Ok(Shard { index, count })
    }

    /// This shard's contiguous part of 0..total.
    pub fn range(&self, total: usize) -> std::ops::Range<usize> {
        let at = |k: usize| ((k as u128 * total as u128) / self.count as u128) as usize;
        at(self.index)..at(self.index + 1)
    }

    /// This shard's contiguous part of 0..total, cut so that every shard gets the same number
    /// (within one) of the indices where `runs` holds: with K of them, shard k starts at the
    /// index of the (k K / n)-th (0-based; shard 0 at 0) and ends where shard k + 1 starts
    /// (the last at total). Two passes of `runs` over 0..total.
    pub fn balanced_range(
        &self,
        total: usize,
        runs: &dyn Fn(usize) -> bool,
    ) -> std::ops::Range<usize> {
        let kept = (0..total).filter(|&i| runs(i)).count();
        let cut = |k: usize| ((k as u128 * kept as u128) / self.count as u128) as usize;
        let (lo, hi) = (cut(self.index), cut(self.index + 1));
        let mut start = if self.index == 0 { Some(0) } else { None };
        let mut end = if self.index + 1 == self.count {
            Some(total)
        } else {
            None
        };
        let mut seen = 0usize;
        for i in 0..total {
            if start.is_some() && end.is_some() {
                break;
            }
            if runs(i) {
                if start.is_none() && seen == lo {
                    start = Some(i);
                }
                if end.is_none() && seen == hi {
                    end = Some(i);
                }
                seen += 1;
            }
        }
        let start = start.unwrap_or(total);
        start..end.unwrap_or(total).max(start)
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl std::str::FromStr for Shard {
    type Err = Error;
    fn from_str(s: &str) -> Result<Shard> {
        Shard::parse(s)
    }
}
