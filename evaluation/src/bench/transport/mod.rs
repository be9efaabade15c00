//! `supervisor bench transport`: one-way latency and throughput of 640x480 RGB-D frames
//! between two processes, iceoryx2 zero-copy against a Unix domain socket with bincode, paced
//! (camera rate) and flat out.
//!
//! This process sends; a second copy of the supervisor binary (`bench transport-peer`)
//! receives, reads every pixel into a checksum, and reports the latencies it saw. Latency is
//! the receiver's CLOCK_MONOTONIC when the frame is usable minus the `Published` stamp the
//! sender put in the frame; "read" latency also covers checksumming all 1.5 MB.
//!
//! Each transport is measured with two ways of waiting, the same for both: blocking in the
//! transport (iceoryx2's event listener; the socket read), and `shm_types::wait`'s
//! spin-then-block (block until just before the next frame is due, spin on a readiness
//! check, block again), which a consumer of a periodic stream can use to avoid paying the
//! receiver's wake-up. The zero-copy receiver waits with `Waiter::wait_for_samples`, the
//! call a pipeline consumer makes. The headline ratio uses spin-then-block on both sides.

mod peer;

pub use peer::peer;

use super::frames::{self, OwnedFrame, TestImages, WIRE_MAX_BYTES};
use super::stats::{self, Summary};
use super::{BenchError, PeerChild, io_err, ipc_err};
use control_proc::timing::sleep_until;
use serde::{Deserialize, Serialize};
use shm_types::topics::Frames;
use shm_types::wait::WaitPolicy;
use shm_types::{Bus, RgbdFrame, Stage, monotonic_ns};
use std::io::Write;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Frames sent before the measured ones, so connections and page mappings are warm.
const WARMUP_FRAMES: u64 = 5;
/// A receiver that sees no frame for this long gives up (the sender died).
const RECEIVE_TIMEOUT: Duration = Duration::from_secs(10);

/// Which transport a peer receives on, and how it waits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PeerMode {
    /// iceoryx2 publish-subscribe on the `Frames` topic, woken by its event service.
    Shm,
    /// A Unix domain stream socket carrying length-prefixed bincode frames, blocking reads.
    Socket,
    /// `Shm`, waiting with [`WaitPolicy::LOW_LATENCY`].
    ShmSpin,
    /// `Socket`, waiting with [`WaitPolicy::LOW_LATENCY`] (also inside a frame's reads).
    SocketSpin,
}

impl PeerMode {
    /// The mode for a transport and a wait policy.
    pub fn of(shm: bool, policy: WaitPolicy) -> Self {
        match (shm, policy) {
            (true, WaitPolicy::Block) => Self::Shm,
            (false, WaitPolicy::Block) => Self::Socket,
            (true, _) => Self::ShmSpin,
            (false, _) => Self::SocketSpin,
        }
    }

    /// Zero-copy (or the socket).
    pub fn is_shm(self) -> bool {
        matches!(self, Self::Shm | Self::ShmSpin)
    }

    /// How the receiver waits.
    pub fn policy(self) -> WaitPolicy {
        match self {
            Self::Shm | Self::Socket => WaitPolicy::Block,
            Self::ShmSpin | Self::SocketSpin => WaitPolicy::LOW_LATENCY,
        }
    }

    /// The `--mode` value.
    pub fn arg(self) -> &'static str {
        match self {
            Self::Shm => "shm",
            Self::Socket => "socket",
            Self::ShmSpin => "shm-spin",
            Self::SocketSpin => "socket-spin",
        }
    }
}

/// What a receiving peer reports back (one JSON line on its stdout).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct PeerReport {
    /// Measured frames received.
    pub received: u64,
    /// Frames whose pixels did not match the expected checksum.
    pub bad_checksums: u64,
    /// Publish-to-usable latency of each received frame, ns.
    pub latency_ns: Vec<u64>,
    /// Publish-to-all-pixels-read latency, ns.
    pub read_latency_ns: Vec<u64>,
    /// Receive time of the first and last measured frame, ns.
    pub first_ns: u64,
    /// See `first_ns`.
    pub last_ns: u64,
    /// Time spent spinning while waiting, ns (the CPU the wait policy costs).
    pub spun_ns: u64,
    /// Frame waits that ended while spinning, and all frame waits.
    pub caught_spinning: u64,
    /// See `caught_spinning`.
    pub waits: u64,
    /// Publish-to-usable latency of the measured frames whose wait ended while spinning, ns.
    pub caught_latency_ns: Vec<u64>,
}

/// The figures of one transport in one case.
#[derive(Debug, Clone, Serialize)]
pub struct SideReport {
    /// Publish-to-usable latency.
    pub latency: Summary,
    /// Publish-to-all-pixels-read latency.
    pub read_latency: Summary,
    /// Frames per second the receiver got.
    pub throughput_fps: f64,
    /// Pixel megabytes per second the receiver got.
    pub throughput_mb_s: f64,
    /// Frames per second the sender sent.
    pub sent_fps: f64,
    /// Measured frames received.
    pub received: u64,
    /// Measured frames sent but never received (zero-copy drops the oldest when the
    /// receiver falls behind; the socket blocks the sender instead).
    pub dropped: u64,
    /// Share of the receiver's wall time spent spinning, percent of one core.
    pub spin_cpu_percent: f64,
    /// Share of frame waits that ended while spinning (no wake-up paid), percent.
    pub caught_spinning_percent: f64,
    /// Median latency of the frames caught spinning, us (None: none was).
    pub caught_latency_median_us: Option<f64>,
}

/// Both transports under one pacing and one wait policy.
#[derive(Debug, Clone, Serialize)]
pub struct PolicyReport {
    /// iceoryx2 zero-copy.
    pub zero_copy: SideReport,
    /// Unix socket + bincode.
    pub socket: SideReport,
    /// Socket median latency / zero-copy median latency.
    pub latency_ratio_median: f64,
    /// Socket p99 latency / zero-copy p99 latency.
    pub latency_ratio_p99: f64,
}

/// Both transports under one pacing.
#[derive(Debug, Clone, Serialize)]
pub struct CaseReport {
    /// "30 Hz" or "flat out".
    pub pace: String,
    /// The headline's wait policy (both sides).
    pub wait: String,
    /// iceoryx2 zero-copy, headline policy.
    pub zero_copy: SideReport,
    /// Unix socket + bincode, headline policy.
    pub socket: SideReport,
    /// Socket median latency / zero-copy median latency, headline policy.
    pub latency_ratio_median: f64,
    /// Socket p99 latency / zero-copy p99 latency, headline policy.
    pub latency_ratio_p99: f64,
    /// Both transports blocking in the transport (no spinning), measured in the same run.
    pub blocking: PolicyReport,
}

/// The whole benchmark, as printed and as written by `--json`.
#[derive(Debug, Clone, Serialize)]
pub struct TransportReport {
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Pixel bytes per frame.
    pub frame_bytes: usize,
    /// Measured frames per run.
    pub frames: u64,
    /// 1-minute load average when the benchmark started.
    pub load_average: f64,
    /// Paced at the camera rate.
    pub paced: CaseReport,
    /// Sent back to back.
    pub flat_out: CaseReport,
    /// The headline: paced socket median / paced zero-copy median (spin-then-block).
    pub latency_ratio_median: f64,
    /// Flat-out socket median / flat-out zero-copy median (spin-then-block).
    pub latency_ratio_median_flat_out: f64,
    /// Paced, both blocking in the transport.
    pub latency_ratio_median_blocking: f64,
}

/// Runs all four measurements and returns the report.
pub fn run(frames: u64, rate_hz: f64) -> Result<TransportReport, BenchError> {
    if frames < 2 {
        return Err(BenchError::Invalid(format!(
            "--frames {frames}: need at least 2 measured frames"
        )));
    }
    if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 10_000.0) {
        return Err(BenchError::Invalid(format!(
            "--rate-hz {rate_hz}: must be a number in (0, 10000]"
        )));
    }
    let load_average = crate::machine::load_average();
    let images = TestImages::new();
    let period = Some((1e9 / rate_hz).round() as u64);
    let paced = case(&format!("{rate_hz} Hz"), frames, period, &images)?;
    let flat_out = case("flat out", frames, None, &images)?;
    Ok(TransportReport {
        width: frames::WIDTH,
        height: frames::HEIGHT,
        frame_bytes: frames::PIXEL_BYTES,
        frames,
        load_average,
        latency_ratio_median: paced.latency_ratio_median,
        latency_ratio_median_flat_out: flat_out.latency_ratio_median,
        latency_ratio_median_blocking: paced.blocking.latency_ratio_median,
        paced,
        flat_out,
    })
}

fn case(
    pace: &str,
    frames: u64,
    period: Option<u64>,
    images: &TestImages,
) -> Result<CaseReport, BenchError> {
    // Interleaved, so a change in the machine's load hits both policies alike.
    let blocking = policy_case(pace, WaitPolicy::Block, frames, period, images)?;
    let spin = policy_case(pace, WaitPolicy::LOW_LATENCY, frames, period, images)?;
    Ok(CaseReport {
        pace: pace.to_string(),
        wait: WaitPolicy::LOW_LATENCY.name().to_string(),
        zero_copy: spin.zero_copy,
        socket: spin.socket,
        latency_ratio_median: spin.latency_ratio_median,
        latency_ratio_p99: spin.latency_ratio_p99,
        blocking,
    })
}

fn policy_case(
    pace: &str,
    policy: WaitPolicy,
    frames: u64,
    period: Option<u64>,
    images: &TestImages,
) -> Result<PolicyReport, BenchError> {
    let zero_copy = send_shm(PeerMode::of(true, policy), frames, period, images)?;
    let socket = send_socket(PeerMode::of(false, policy), frames, period, images)?;
    let ratio = |num: f64, den: f64, what: &str| {
        stats::ratio(num, den).ok_or_else(|| {
            BenchError::Invalid(format!(
                "{pace}, {}: {what} ratio of {num} / {den} is not finite",
                policy.name()
            ))
        })
    };
    Ok(PolicyReport {
        latency_ratio_median: ratio(
            socket.latency.median_us,
            zero_copy.latency.median_us,
            "median",
        )?,
        latency_ratio_p99: ratio(socket.latency.p99_us, zero_copy.latency.p99_us, "p99")?,
        zero_copy,
        socket,
    })
}

/// The printable table: per pace, both wait policies side by side.
pub fn table(r: &TransportReport) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "frame transport: {}x{} RGB-D ({:.2} MB of pixels), {} measured frames per run, \
         two processes; load average {:.2} at start",
        r.width,
        r.height,
        r.frame_bytes as f64 / 1e6,
        r.frames,
        r.load_average
    );
    let _ = writeln!(
        out,
        "{:<9} {:<16} {:<22} {:>12} {:>16} {:>8}",
        "PACE", "WAIT", "FIGURE", "ZERO-COPY", "SOCKET+BINCODE", "RATIO"
    );
    for case in [&r.paced, &r.flat_out] {
        let headline = PolicyReport {
            zero_copy: case.zero_copy.clone(),
            socket: case.socket.clone(),
            latency_ratio_median: case.latency_ratio_median,
            latency_ratio_p99: case.latency_ratio_p99,
        };
        for (k, (wait, p)) in [(case.wait.as_str(), &headline), ("block", &case.blocking)]
            .into_iter()
            .enumerate()
        {
            let (z, s) = (&p.zero_copy, &p.socket);
            let caught = |v: Option<f64>| v.unwrap_or(f64::NAN);
            let rows: [(&str, f64, f64); 10] = [
                (
                    "latency median us",
                    z.latency.median_us,
                    s.latency.median_us,
                ),
                ("latency p99 us", z.latency.p99_us, s.latency.p99_us),
                ("latency max us", z.latency.max_us, s.latency.max_us),
                (
                    "read-all median us",
                    z.read_latency.median_us,
                    s.read_latency.median_us,
                ),
                (
                    "read-all p99 us",
                    z.read_latency.p99_us,
                    s.read_latency.p99_us,
                ),
                ("throughput fps", z.throughput_fps, s.throughput_fps),
                ("dropped frames", z.dropped as f64, s.dropped as f64),
                ("spinning % core", z.spin_cpu_percent, s.spin_cpu_percent),
                (
                    "caught spinning %",
                    z.caught_spinning_percent,
                    s.caught_spinning_percent,
                ),
                (
                    "caught: median us",
                    caught(z.caught_latency_median_us),
                    caught(s.caught_latency_median_us),
                ),
            ];
            for (i, (name, zv, sv)) in rows.iter().enumerate() {
                let pace = if i == 0 && k == 0 {
                    case.pace.as_str()
                } else {
                    ""
                };
                let wait = if i == 0 { wait } else { "" };
                let ratio = match i {
                    0 => format!("{:.1}x", p.latency_ratio_median),
                    1 => format!("{:.1}x", p.latency_ratio_p99),
                    _ => String::new(),
                };
                let _ = writeln!(
                    out,
                    "{pace:<9} {wait:<16} {name:<22} {:>12} {:>16} {ratio:>8}",
                    format!("{zv:.1}"),
                    format!("{sv:.1}"),
                );
            }
        }
    }
    let _ = writeln!(
        out,
        "ratio = socket / zero-copy. latency: publish stamp to frame usable by the receiver; \
         read-all: to every pixel checksummed.\nwait: block = in the transport (event \
         listener / socket read); spin-then-block = shm_types::wait (sleep until 2 ms before \
         the next frame is due, spin up to 4 ms on a readiness check, then block), both sides alike."
    );
    let met = if r.latency_ratio_median >= 10.0 {
        "met"
    } else {
        "MISSED"
    };
    let _ = writeln!(
        out,
        "target: zero-copy median latency >= 10x lower than the socket ({}, {}): {met} ({:.1}x; \
         {:.1}x when both block)",
        r.paced.pace, r.paced.wait, r.latency_ratio_median, r.latency_ratio_median_blocking
    );
    out
}

/// Sequence number of the `i`-th frame sent: warm-up frames are 0, measured ones 1..=frames.
fn seq_of(i: u64) -> u64 {
    if i < WARMUP_FRAMES {
        0
    } else {
        i - WARMUP_FRAMES + 1
    }
}

/// Sends every frame, paced or not, calling `send(seq)`; returns the measured send rate.
/// The sender stays on the normal scheduler: on SCHED_FIFO it kept to its schedule better
/// (frames caught spinning 40-60 % -> 48-64 % at load 5-8) but preempted the receiver
/// spinning on its core, and the frames caught cost 48-52 us instead of 7-8.
fn send_all(
    frames: u64,
    period: Option<u64>,
    mut send: impl FnMut(u64) -> Result<(), BenchError>,
) -> Result<f64, BenchError> {
    let mut deadline = monotonic_ns();
    let mut first = 0;
    for i in 0..WARMUP_FRAMES + frames {
        if let Some(p) = period {
            deadline += p;
            sleep_until(deadline);
        }
        super::check_interrupt()?;
        let seq = seq_of(i);
        if seq == 1 {
            first = monotonic_ns();
        }
        send(seq)?;
    }
    Ok(stats::rate_hz(frames, monotonic_ns() - first).unwrap_or(0.0))
}

fn send_shm(
    mode: PeerMode,
    frames: u64,
    period: Option<u64>,
    images: &TestImages,
) -> Result<SideReport, BenchError> {
    let ns = format!("bench_{}", std::process::id());
    let report = measure_shm(mode, &ns, frames, period, images);
    // Every port and the peer are gone now, on success or error: the files can go.
    shm_types::bus::remove_namespace_files(&ns);
    report
}

fn measure_shm(
    mode: PeerMode,
    ns: &str,
    frames: u64,
    period: Option<u64>,
    images: &TestImages,
) -> Result<SideReport, BenchError> {
    let bus = Bus::with_namespace("bench_sender", ns, false)?;
    let publisher = bus.publisher::<Frames>()?;
    let notifier = bus.notifier::<Frames>()?;
    let mut peer = PeerChild::transport(mode, ns, None, frames)?;
    peer.expect_line("ready")?;
    let sent_fps = send_all(frames, period, |seq| {
        let mut sample = publisher
            .loan_uninit()
            .map_err(ipc_err("loaning a frame"))?;
        let frame = RgbdFrame::init_in_place(sample.payload_mut(), seq);
        frame.trace.stamp(Stage::Captured);
        images.fill(frame);
        frame.trace.stamp(Stage::Published);
        // SAFETY: `init_in_place` wrote the header and `fill` every used pixel; the
        // unused tail is plain integers (see `RgbdFrame::init_in_place`).
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(ipc_err("sending a frame"))?;
        notifier
            .notify()
            .map_err(ipc_err("notifying the receiver"))?;
        Ok(())
    })?;
    side(peer.finish()?, frames, sent_fps)
}

fn socket_path() -> PathBuf {
    std::env::temp_dir().join(format!("dinobot-bench-{}.sock", std::process::id()))
}

fn send_socket(
    mode: PeerMode,
    frames: u64,
    period: Option<u64>,
    images: &TestImages,
) -> Result<SideReport, BenchError> {
    let path = socket_path();
    let _ = std::fs::remove_file(&path);
    let listener =
        UnixListener::bind(&path).map_err(io_err(format!("binding socket {}", path.display())))?;
    let mut peer = PeerChild::transport(mode, "", Some(&path), frames)?;
    let accepted = accept(&listener, &mut peer);
    let _ = std::fs::remove_file(&path);
    let mut stream = accepted?;
    peer.expect_line("ready")?;
    let mut frame = OwnedFrame::new();
    let mut out = vec![0u8; 4 + WIRE_MAX_BYTES];
    let sent_fps = send_all(frames, period, |seq| {
        frame.trace = shm_types::Trace::new(seq);
        frame.trace.stamp(Stage::Captured);
        frame.fill(images, seq);
        frame.trace.stamp(Stage::Published);
        let n =
            bincode::serde::encode_into_slice(frame.wire(), &mut out[4..], frames::wire_config())
                .map_err(|e| BenchError::Invalid(format!("encoding frame {seq}: {e}")))?;
        out[..4].copy_from_slice(&(n as u32).to_le_bytes());
        stream
            .write_all(&out[..4 + n])
            .map_err(io_err(format!("writing frame {seq} to the socket")))
    })?;
    side(peer.finish()?, frames, sent_fps)
}

/// Accepts the peer's connection, giving up if the peer exits or takes over 10 s.
fn accept(listener: &UnixListener, peer: &mut PeerChild) -> Result<UnixStream, BenchError> {
    listener
        .set_nonblocking(true)
        .map_err(io_err("setting the listener non-blocking"))?;
    let start = Instant::now();
    loop {
        match listener.accept() {
            Ok((stream, _)) => {
                stream
                    .set_nonblocking(false)
                    .map_err(io_err("setting the socket blocking"))?;
                return Ok(stream);
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(e) => return Err(io_err("accepting the peer's connection")(e)),
        }
        peer.check_alive()?;
        super::check_interrupt()?;
        if start.elapsed() > RECEIVE_TIMEOUT {
            return Err(BenchError::Peer(
                "the receiving peer did not connect within 10 s".into(),
            ));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn side(report: PeerReport, frames: u64, sent_fps: f64) -> Result<SideReport, BenchError> {
    if report.bad_checksums > 0 {
        return Err(BenchError::Peer(format!(
            "{} of {} frames arrived with wrong pixels (checksum mismatch)",
            report.bad_checksums, report.received
        )));
    }
    let none = || BenchError::Peer("the receiver got no measured frame".into());
    let latency = stats::summarize(&report.latency_ns).ok_or_else(none)?;
    let read_latency = stats::summarize(&report.read_latency_ns).ok_or_else(none)?;
    let span_ns = report.last_ns.saturating_sub(report.first_ns);
    let fps = stats::rate_hz(report.received, span_ns).unwrap_or(0.0);
    Ok(SideReport {
        latency,
        read_latency,
        throughput_fps: fps,
        throughput_mb_s: fps * frames::PIXEL_BYTES as f64 / 1e6,
        sent_fps,
        received: report.received,
        dropped: frames.saturating_sub(report.received),
        spin_cpu_percent: 100.0 * report.spun_ns as f64 / span_ns.max(1) as f64,
        caught_spinning_percent: 100.0 * report.caught_spinning as f64 / report.waits.max(1) as f64,
        caught_latency_median_us: stats::summarize(&report.caught_latency_ns).map(|s| s.median_us),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use peer::Recorder;

    #[test]
    fn warmup_frames_are_zero_then_measured_count_from_one() {
        let seqs: Vec<u64> = (0..WARMUP_FRAMES + 3).map(seq_of).collect();
        let mut want = vec![0; WARMUP_FRAMES as usize];
        want.extend([1, 2, 3]);
        assert_eq!(seqs, want);
    }

    #[test]
    fn recorder_checks_pixels_and_stops_at_the_last_frame() {
        let images = TestImages::new();
        let mut rec = Recorder::new(2);
        let depth = frames::u16_bytes(images.depth(1)).to_vec();
        rec.record(0, 0, 5, &[], &[]);
        assert_eq!(rec.report.received, 0, "warm-up frames are not booked");
        rec.record(1, 100, 350, images.rgb(1), &depth);
        assert!(!rec.done);
        rec.record(2, 400, 500, images.rgb(1), &depth);
        assert!(rec.done);
        assert_eq!(rec.report.received, 2);
        assert_eq!(
            rec.report.bad_checksums, 1,
            "frame 2 carried frame 1's pixels"
        );
        assert_eq!(rec.report.latency_ns, vec![250, 100]);
        assert!(rec.report.read_latency_ns.iter().all(|&v| v > 100));
    }
}
