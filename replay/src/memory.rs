//! The memory budget check done before the store is allocated.

use thiserror::Error;

/// Why the store may not be allocated.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum MemoryError {
    #[error(
        "the store needs {need_mib} MiB for {capacity} transitions but only {allowed_mib} MiB may be used \
         ({fraction} of MemAvailable {available_mib} MiB); lower replay.capacity_transitions"
    )]
    TooLarge {
        capacity: usize,
        need_mib: u64,
        allowed_mib: u64,
        available_mib: u64,
        fraction: f64,
    },
    #[error("cannot read MemAvailable from /proc/meminfo: {0}")]
    Unreadable(String),
}

/// `MemAvailable` of /proc/meminfo, bytes.
pub fn mem_available_bytes() -> Result<u64, MemoryError> {
    let text = std::fs::read_to_string("/proc/meminfo")
        .map_err(|e| MemoryError::Unreadable(e.to_string()))?;
    parse_mem_available(&text).ok_or_else(|| MemoryError::Unreadable("no MemAvailable line".into()))
}

/// Parses the `MemAvailable:  <n> kB` line.
pub fn parse_mem_available(meminfo: &str) -> Option<u64> {
    let line = meminfo.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let mut parts = line.split_whitespace().skip(1);
    let n: u64 = parts.next()?.parse().ok()?;
    match parts.next() {
        Some("kB") | None => Some(n * 1024),
        _ => None,
    }
}

/// Checks `need` bytes against `fraction` of `available` bytes.
pub fn check_budget(
    capacity: usize,
    need: u64,
    available: u64,
    fraction: f64,
) -> Result<(), MemoryError> {
    let allowed = (available as f64 * fraction) as u64;
    if need > allowed {
        let mib = |b: u64| b / (1 << 20);
        return Err(MemoryError::TooLarge {
            capacity,
            need_mib: mib(need),
            allowed_mib: mib(allowed),
            available_mib: mib(available),
            fraction,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_meminfo() {
        let text = "MemTotal:       24000000 kB\nMemFree:  100 kB\nMemAvailable:   22826456 kB\n";
        assert_eq!(parse_mem_available(text), Some(22826456 * 1024));
        assert_eq!(parse_mem_available("MemTotal: 5 kB\n"), None);
        assert_eq!(parse_mem_available("MemAvailable: x kB\n"), None);
    }

    #[test]
    fn budget_refuses_with_numbers() {
        check_budget(10, 800, 1000, 0.8).unwrap();
        let e = check_budget(1_000_000, 50 << 30, 20 << 30, 0.8).unwrap_err();
        assert_eq!(
            e,
            MemoryError::TooLarge {
                capacity: 1_000_000,
                need_mib: 50 << 10,
                allowed_mib: 16 << 10,
                available_mib: 20 << 10,
                fraction: 0.8
            }
        );
        assert!(e.to_string().contains("lower replay.capacity_transitions"));
    }
}
