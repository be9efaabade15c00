//! CPU time of the calling thread: what benchmarks measure so that the other processes of a
//! shared machine do not count.

/// CPU time this thread has used, milliseconds (`CLOCK_THREAD_CPUTIME_ID`).
pub fn thread_cpu_ms() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 * 1e-6
}

#[cfg(test)]
mod tests {
    #[test]
    fn thread_cpu_time_grows_with_work() {
        let t0 = super::thread_cpu_ms();
        let mut x = 0u64;
        while super::thread_cpu_ms() - t0 < 2.0 {
            x = std::hint::black_box(x.wrapping_add(1));
        }
        assert!(super::thread_cpu_ms() > t0);
    }
}
