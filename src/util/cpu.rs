//! The CPU time this process has used (user + system, all threads), for learning curves against
//! CPU-hours rather than wall time on a shared machine.

/// Clock ticks per second of `/proc/self/stat` (Linux's `USER_HZ`, 100 on every architecture it
/// exports to user space).
const USER_HZ: f64 = 100.0;

/// User + system CPU seconds of this process so far, where `/proc/self/stat` tells (Linux).
pub fn cpu_seconds() -> Option<f64> {
    parse_stat(&std::fs::read_to_string("/proc/self/stat").ok()?)
}

/// `utime + stime` (fields 14 and 15) of a `/proc/PID/stat` line, in seconds. The command name
/// (field 2) may hold spaces and parentheses: fields are counted after its last `)`.
fn parse_stat(line: &str) -> Option<f64> {
    let rest = &line[line.rfind(')')? + 1..];
    let mut f = rest.split_whitespace().skip(11);
    let (user, system): (u64, u64) = (f.next()?.parse().ok()?, f.next()?.parse().ok()?);
    Some((user + system) as f64 / USER_HZ)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stat_fields_after_the_command_name() {
        let line = "4242 (opal (x) y) R 1 2 3 4 5 6 7 8 9 10 250 125 0 0 20 0 9 0 100 0 0";
        assert_eq!(parse_stat(line), Some(3.75));
        assert_eq!(parse_stat("4242 (x) R 1 2"), None);
        let now = cpu_seconds().expect("Linux has /proc/self/stat");
        // burn some CPU time and see it counted
        let mut x = 0u64;
        for i in 0..300_000_000u64 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(i);
        }
        std::hint::black_box(x);
        assert!(cpu_seconds().unwrap() > now, "the clock moves");
    }
}
