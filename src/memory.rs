//! Sizes checked before they are allocated: a count from the command line or a design
//! (variants, cycle repeats, random samples, steps) times what each holds in memory, against
//! the memory this machine has, so that a mistyped count fails with an estimate instead of an
//! allocation abort.

/// The memory this process may count on (bytes): `MemAvailable` of /proc/meminfo, or its cgroup's
/// limit where that is lower; 8 GiB where neither can be read.
pub fn available_bytes() -> f64 {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok().and_then(|t| {
        t.lines()
            .find(|l| l.starts_with("MemAvailable:"))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|kb| kb.parse::<f64>().ok())
            .map(|kb| kb * 1024.0)
    });
    let cgroup = std::fs::read_to_string("/sys/fs/cgroup/memory.max")
        .ok()
        .and_then(|t| t.trim().parse::<f64>().ok());
    match (meminfo, cgroup) {
        (Some(a), Some(b)) => a.min(b),
        (Some(a), None) => a,
        (None, Some(b)) => b,
        (None, None) => 8.0 * (1u64 << 30) as f64,
    }
}

/// The share of [`available_bytes`] one command may plan to use.
pub const SHARE: f64 = 0.5;

/// Refuses `what` (e.g. "--variants 100000000") when `bytes` (its estimate) is over [`SHARE`] of
/// the available memory; the message gives the estimate, what each unit costs, and the limit.
pub fn check(what: &str, count: f64, bytes_each: f64, unit: &str) -> Result<(), String> {
    check_against(what, count, bytes_each, unit, available_bytes())
}

/// [`check`] against `available` bytes.
pub fn check_against(
    what: &str,
    count: f64,
    bytes_each: f64,
    unit: &str,
    available: f64,
) -> Result<(), String> {
    let need = count * bytes_each;
    let limit = available * SHARE;
    if need.is_finite() && need <= limit {
        return Ok(());
    }
    Err(format!(
        "{what} would need about {} of memory ({} per {unit}), more than the {} this command may use (half of the {} available): give a smaller count",
        human(need),
        human(bytes_each),
        human(limit),
        human(available)
    ))
}

/// Bytes in words: "512 B", "3.2 GB".
pub fn human(bytes: f64) -> String {
    if !bytes.is_finite() {
        return "an unbounded amount".into();
    }
    let units = ["B", "kB", "MB", "GB", "TB", "PB", "EB"];
    let mut x = bytes;
    let mut k = 0;
    while x >= 1000.0 && k + 1 < units.len() {
        x /= 1000.0;
        k += 1;
    }
    if k == 0 {
        format!("{x:.0} {}", units[k])
    } else {
        format!("{x:.1} {}", units[k])
    }
}

/// What one variant of a run holds in memory on either path (bytes): its parameters and name,
/// the kernel's parameter, state and partial-sum buffers, and its results row.
pub const BYTES_PER_VARIANT: f64 = 4096.0;
/// What one step of a cycle holds (bytes): the cycle's columns, the step inputs on the host and
/// on the device.
pub const BYTES_PER_STEP: f64 = 160.0;
/// What one recorded step decision holds per variant and path (bytes).
pub const BYTES_PER_DECISION: f64 = 4.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_count_over_half_the_memory_is_refused_with_its_estimate() {
        let gb = 1e9;
        assert!(check_against("--variants 1000", 1000.0, 4096.0, "variant", 8.0 * gb).is_ok());
        let e =
            check_against("--variants 100000000", 1e8, 4096.0, "variant", 8.0 * gb).unwrap_err();
        assert!(e.contains("--variants 100000000"), "{e}");
        assert!(e.contains("409.6 GB"), "the estimate: {e}");
        assert!(e.contains("4.1 kB per variant"), "{e}");
        assert!(e.contains("4.0 GB this command may use"), "{e}");
        // An overflowing estimate is refused, not wrapped.
        assert!(check_against("x", f64::INFINITY, 1.0, "unit", gb).is_err());
    }
}
