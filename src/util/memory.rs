//! How much memory a job may take: what the machine has available (`MemAvailable` of
//! `/proc/meminfo`), or less where [`LIMIT_VAR`] says so; and the refusal of a job whose
//! estimate exceeds it, before anything is allocated.

use crate::error::{Error, Result};

/// The environment variable that caps the memory a job may take, in bytes or with a K, M or G
/// suffix (powers of 1024), e.g. `OPAL_MAX_MEMORY=8G`.
pub const LIMIT_VAR: &str = "OPAL_MAX_MEMORY";

fn parse_size(s: &str) -> Option<u64> {
    let s = s.trim();
    let (digits, unit) = match s.char_indices().last()? {
        (i, c) if c.is_ascii_alphabetic() => (&s[..i], c.to_ascii_uppercase()),
        _ => (s, 'B'),
    };
    let shift = match unit {
        'B' => 0,
        'K' => 10,
        'M' => 20,
        'G' => 30,
        'T' => 40,
        _ => return None,
    };
    digits.trim().parse::<u64>().ok()?.checked_mul(1 << shift)
}

/// The bytes a job may take: [`LIMIT_VAR`] where set, else the machine's available memory
/// (`None` where neither is known).
pub fn limit() -> Result<Option<u64>> {
    if let Ok(v) = std::env::var(LIMIT_VAR) {
        return parse_size(&v)
            .map(Some)
            .ok_or_else(|| Error::Usage(format!("{LIMIT_VAR}={v}: expected bytes, or a number with K, M, G or T")));
    }
    let info = std::fs::read_to_string("/proc/meminfo").unwrap_or_default();
    let kb = info
        .lines()
        .find(|l| l.starts_with("MemAvailable:"))
        .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok());
    Ok(kb.map(|k| k * 1024))
}

/// Refuse a job of `what` whose estimate `bytes` exceeds [`limit`]; `advice` says how to make
/// it smaller.
pub fn check(what: &str, bytes: u64, advice: &str) -> Result<()> {
    match limit()? {
        Some(max) if bytes > max => Err(Error::Usage(format!(
            "{what} needs about {} of memory, more than the {} available ({LIMIT_VAR} or the machine's free memory): \
             {advice}",
            human(bytes),
            human(max)
        ))),
        _ => Ok(()),
    }
}

/// Bytes as GB (one decimal) from 1 GB, else MB.
fn human(bytes: u64) -> String {
    if bytes >= 1_000_000_000 {
        format!("{:.1} GB", bytes as f64 / 1e9)
    } else {
        format!("{:.0} MB", bytes as f64 / 1e6)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes() {
        assert_eq!(parse_size("1024"), Some(1024));
        assert_eq!(parse_size("8G"), Some(8 << 30));
        assert_eq!(parse_size("512m"), Some(512 << 20));
        assert_eq!(parse_size("x"), None);
        assert_eq!(parse_size("9Q"), None);
        assert_eq!(parse_size("99999999999T"), None);
    }
}
