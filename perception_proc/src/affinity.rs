//! The CPUs perception runs on (`[perception] cpu_affinity`).

use anyhow::{Result, anyhow};

/// Keeps this thread, and every thread started after it (ONNX Runtime's pool, the worker),
/// on `cpus` (empty: anywhere). Then a real-time control loop pinned to another CPU never
/// waits for a core, and the model never loses its cache to the loop.
pub fn pin_process(cpus: &[usize]) -> Result<()> {
    if cpus.is_empty() {
        return Ok(());
    }
    // SAFETY: a zeroed cpu_set_t is a valid empty set; every CPU was checked against
    // CPU_SETSIZE by the config; pid 0 is the calling thread; `got` is writable.
    let got = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus {
            libc::CPU_SET(c, &mut set);
        }
        let size = std::mem::size_of::<libc::cpu_set_t>();
        if libc::sched_setaffinity(0, size, &set) != 0 {
            return Err(anyhow!(
                "perception.cpu_affinity = {cpus:?}: {}; list CPUs this machine has (see nproc)",
                std::io::Error::last_os_error()
            ));
        }
        let mut got: libc::cpu_set_t = std::mem::zeroed();
        libc::sched_getaffinity(0, size, &mut got);
        got
    };
    // The kernel silently drops CPUs that are offline or absent: say so instead.
    // SAFETY: CPU_ISSET reads within the set (CPUs checked against CPU_SETSIZE).
    let missing: Vec<usize> = cpus
        .iter()
        .copied()
        .filter(|&c| !unsafe { libc::CPU_ISSET(c, &got) })
        .collect();
    if !missing.is_empty() {
        return Err(anyhow!(
            "perception.cpu_affinity = {cpus:?}: CPU(s) {missing:?} are not available here; \
             list CPUs this machine has (see nproc)"
        ));
    }
    tracing::info!("perception runs on CPU(s) {cpus:?}");
    Ok(())
}
