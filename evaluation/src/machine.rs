//! What a report says about the machine it was measured on.

/// The 1-minute load average (0 when /proc is unreadable): figures on a busy machine say so.
pub fn load_average() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(0.0)
}
