//! Asking the OS for real-time treatment of the loop thread: SCHED_FIFO, locked memory and an
//! optional CPU pin. Each request may be refused (no privilege); the report says what held.

use std::fmt;

/// What the loop thread got.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RealtimeReport {
    /// SCHED_FIFO priority granted, or the OS error.
    pub fifo: Option<Result<i32, String>>,
    /// Whether mlockall succeeded, or the OS error.
    pub mlock: Option<Result<(), String>>,
    /// CPU pinned to, or the OS error.
    pub cpu: Option<Result<usize, String>>,
}

fn os_error() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Puts the calling thread on SCHED_FIFO at `priority` (1..=99).
pub fn request_fifo(priority: i32) -> Result<i32, String> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pid 0 is the calling thread; `param` is a valid sched_param.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(priority)
    } else {
        Err(os_error())
    }
}

/// Locks current and future pages so the loop never waits on a page fault.
///
/// Refused up front when a finite RLIMIT_MEMLOCK applies (not root): with MCL_FUTURE every
/// later mapping counts against it, and hitting it would make allocations and new
/// shared-memory segments fail mid-run.
pub fn lock_memory() -> Result<(), String> {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `lim` is a valid, writable rlimit.
    let got = unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut lim) } == 0;
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    if got && !root && lim.rlim_cur != libc::RLIM_INFINITY {
        return Err(format!(
            "RLIMIT_MEMLOCK is {} KiB; `ulimit -l unlimited` or run as root",
            lim.rlim_cur / 1024
        ));
    }
    // SAFETY: plain syscall with constant flags.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 { Ok(()) } else { Err(os_error()) }
}

/// Pins the calling thread to `cpu`.
pub fn pin_to_cpu(cpu: usize) -> Result<usize, String> {
    if cpu >= libc::CPU_SETSIZE as usize {
        return Err(format!("cpu {cpu} is beyond CPU_SETSIZE"));
    }
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET stays within it (checked above);
    // pid 0 is the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0 {
            Ok(cpu)
        } else {
            Err(os_error())
        }
    }
}

/// Asks for 1 ns timer slack on the calling thread, so absolute-deadline sleeps are not
/// rounded up by the default 50 us (normal threads; real-time ones get none anyway).
pub fn minimal_timer_slack() -> bool {
    // SAFETY: PR_SET_TIMERSLACK takes one unsigned long argument.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) == 0 }
}

/// Applies what is asked for: FIFO when `priority > 0`, mlockall when `lock`, a pin when
/// `cpu` is set. Call it from the loop thread, after helper threads are spawned (they would
/// inherit the policy otherwise).
pub fn apply(priority: i32, lock: bool, cpu: Option<usize>) -> RealtimeReport {
    minimal_timer_slack();
    RealtimeReport {
        cpu: cpu.map(pin_to_cpu),
        mlock: lock.then(lock_memory),
        fifo: (priority > 0).then(|| request_fifo(priority)),
    }
}

impl RealtimeReport {
    /// Short form for heartbeat details: `fifo50 mlock cpu1`, `normal-sched`...
    pub fn tag(&self) -> &'static str {
        match (&self.fifo, &self.mlock) {
            (Some(Ok(_)), Some(Ok(()))) => "rt+mlock",
            (Some(Ok(_)), _) => "rt",
            (_, Some(Ok(()))) => "non-rt+mlock",
            _ => "non-rt",
        }
    }

    /// Whether anything asked for was refused.
    pub fn any_refused(&self) -> bool {
        matches!(self.fifo, Some(Err(_)))
            || matches!(self.mlock, Some(Err(_)))
            || matches!(self.cpu, Some(Err(_)))
    }
}

impl fmt::Display for RealtimeReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.fifo {
            None => write!(f, "normal scheduler (sched_fifo_priority = 0)")?,
            Some(Ok(p)) => write!(f, "SCHED_FIFO priority {p}")?,
            Some(Err(e)) => write!(
                f,
                "SCHED_FIFO refused ({e}; needs root or CAP_SYS_NICE), normal scheduler"
            )?,
        }
        match &self.mlock {
            None => write!(f, ", memory not locked (lock_memory = false)")?,
            Some(Ok(())) => write!(f, ", memory locked")?,
            Some(Err(e)) => write!(
                f,
                ", mlockall refused ({e}; raise RLIMIT_MEMLOCK or run as root)"
            )?,
        }
        match &self.cpu {
            None => Ok(()),
            Some(Ok(c)) => write!(f, ", pinned to CPU {c}"),
            Some(Err(e)) => write!(f, ", CPU pin refused ({e})"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_says_what_was_refused() {
        let r = RealtimeReport {
            fifo: Some(Err("Operation not permitted".into())),
            mlock: Some(Ok(())),
            cpu: None,
        };
        assert!(r.any_refused());
        assert!(r.to_string().contains("SCHED_FIFO refused"));
        assert_eq!(r.tag(), "non-rt+mlock");
        let none = apply(0, false, None);
        assert!(!none.any_refused());
        assert!(none.to_string().contains("normal scheduler"));
    }
}
