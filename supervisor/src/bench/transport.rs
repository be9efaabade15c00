//! `supervisor bench transport`: one-way latency and throughput of 640x480 RGB-D frames
//! between two processes, iceoryx2 zero-copy against a Unix domain socket with bincode, paced
//! (camera rate) and flat out.
//!
//! This process sends; a second copy of the supervisor binary (`bench transport-peer`)
//! receives, reads every pixel into a checksum, and reports the latencies it saw. Latency is
//! the receiver's CLOCK_MONOTONIC when the frame is usable minus the `Published` stamp the
//! sender put in the frame; "read" latency also covers checksumming all 1.5 MB.

use super::frames::{self, OwnedFrame, TestImages, WIRE_MAX_BYTES, WireFrame};
use super::stats::{self, Summary};
use super::{BenchError, PeerChild, io_err, ipc_err};
use control_proc::timing::sleep_until;
use serde::{Deserialize, Serialize};
use shm_types::topics::Frames;
use shm_types::{Bus, RgbdFrame, Stage, monotonic_ns};
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Frames sent before the measured ones, so connections and page mappings are warm.
const WARMUP_FRAMES: u64 = 5;
/// A receiver that sees no frame for this long gives up (the sender died).
const RECEIVE_TIMEOUT: Duration = Duration::from_secs(10);

/// Which transport a peer receives on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PeerMode {
    /// iceoryx2 publish-subscribe on the `Frames` topic, woken by its event service.
    Shm,
    /// A Unix domain stream socket carrying length-prefixed bincode frames.
    Socket,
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
}

/// Both transports under one pacing.
#[derive(Debug, Clone, Serialize)]
pub struct CaseReport {
    /// "30 Hz" or "flat out".
    pub pace: String,
    /// iceoryx2 zero-copy.
    pub zero_copy: SideReport,
    /// Unix socket + bincode.
    pub socket: SideReport,
    /// Socket median latency / zero-copy median latency.
    pub latency_ratio_median: f64,
    /// Socket p99 latency / zero-copy p99 latency.
    pub latency_ratio_p99: f64,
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
    /// The headline: paced socket median / paced zero-copy median.
    pub latency_ratio_median: f64,
    /// Flat-out socket median / flat-out zero-copy median.
    pub latency_ratio_median_flat_out: f64,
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
    let load_average = super::load_average();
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
    let zero_copy = send_shm(frames, period, images)?;
    let socket = send_socket(frames, period, images)?;
    let ratio = |num: f64, den: f64, what: &str| {
        stats::ratio(num, den).ok_or_else(|| {
            BenchError::Invalid(format!(
                "{pace}: {what} ratio of {num} / {den} is not finite"
            ))
        })
    };
    Ok(CaseReport {
        pace: pace.to_string(),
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

/// Sequence number of the `i`-th frame sent: warm-up frames are 0, measured ones 1..=frames.
fn seq_of(i: u64) -> u64 {
    if i < WARMUP_FRAMES {
        0
    } else {
        i - WARMUP_FRAMES + 1
    }
}

/// Sends every frame, paced or not, calling `send(seq)`; returns the measured send rate.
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
    frames: u64,
    period: Option<u64>,
    images: &TestImages,
) -> Result<SideReport, BenchError> {
    let ns = format!("bench_{}", std::process::id());
    let report = measure_shm(&ns, frames, period, images);
    // Every port and the peer are gone now, on success or error: the files can go.
    shm_types::bus::remove_namespace_files(&ns);
    report
}

fn measure_shm(
    ns: &str,
    frames: u64,
    period: Option<u64>,
    images: &TestImages,
) -> Result<SideReport, BenchError> {
    let bus = Bus::with_namespace("bench_sender", ns, false)?;
    let publisher = bus.publisher::<Frames>()?;
    let notifier = bus.notifier::<Frames>()?;
    let mut peer = PeerChild::transport(PeerMode::Shm, ns, None, frames)?;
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
    frames: u64,
    period: Option<u64>,
    images: &TestImages,
) -> Result<SideReport, BenchError> {
    let path = socket_path();
    let _ = std::fs::remove_file(&path);
    let listener =
        UnixListener::bind(&path).map_err(io_err(format!("binding socket {}", path.display())))?;
    let mut peer = PeerChild::transport(PeerMode::Socket, "", Some(&path), frames)?;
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
    let fps = stats::rate_hz(
        report.received,
        report.last_ns.saturating_sub(report.first_ns),
    )
    .unwrap_or(0.0);
    Ok(SideReport {
        latency,
        read_latency,
        throughput_fps: fps,
        throughput_mb_s: fps * frames::PIXEL_BYTES as f64 / 1e6,
        sent_fps,
        received: report.received,
        dropped: frames.saturating_sub(report.received),
    })
}

/// Books received frames against what was sent.
struct Recorder {
    images: TestImages,
    frames: u64,
    report: PeerReport,
    done: bool,
}

impl Recorder {
    fn new(frames: u64) -> Self {
        Self {
            images: TestImages::new(),
            frames,
            report: PeerReport {
                latency_ns: Vec::with_capacity(frames as usize),
                read_latency_ns: Vec::with_capacity(frames as usize),
                ..PeerReport::default()
            },
            done: false,
        }
    }

    /// Books frame `seq`, usable at `now_ns`, by reading all its pixels.
    fn record(&mut self, seq: u64, published_ns: u64, now_ns: u64, rgb: &[u8], depth: &[u8]) {
        if seq == 0 {
            return;
        }
        let sum = frames::checksum(rgb, depth);
        let read_ns = monotonic_ns();
        let r = &mut self.report;
        if sum != self.images.expected(seq) {
            r.bad_checksums += 1;
        }
        r.received += 1;
        r.latency_ns.push(now_ns.saturating_sub(published_ns));
        r.read_latency_ns.push(read_ns.saturating_sub(published_ns));
        if r.first_ns == 0 {
            r.first_ns = now_ns;
        }
        r.last_ns = now_ns;
        self.done |= seq >= self.frames;
    }
}

/// The receiving side: `bench transport-peer`. Prints `ready`, then one JSON report line.
pub fn peer(
    mode: PeerMode,
    bus: Option<&str>,
    socket: Option<&Path>,
    frames: u64,
) -> Result<(), BenchError> {
    let report = match (mode, bus, socket) {
        (PeerMode::Shm, Some(ns), _) => receive_shm(ns, frames)?,
        (PeerMode::Socket, _, Some(path)) => receive_socket(path, frames)?,
        (PeerMode::Shm, None, _) => return Err(BenchError::Invalid("shm peer needs --bus".into())),
        (PeerMode::Socket, _, None) => {
            return Err(BenchError::Invalid("socket peer needs --socket".into()));
        }
    };
    let line = serde_json::to_string(&report).map_err(|e| BenchError::Invalid(e.to_string()))?;
    say(&line)
}

fn say(line: &str) -> Result<(), BenchError> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{line}")
        .and_then(|()| out.flush())
        .map_err(io_err("writing to the sender"))
}

fn receive_shm(ns: &str, frames: u64) -> Result<PeerReport, BenchError> {
    let bus = Bus::with_namespace("bench_receiver", ns, false)?;
    let subscriber = bus.subscriber::<Frames>()?;
    let listener = bus.listener::<Frames>()?;
    // A subscriber connects inside receive(): do that before telling the sender to start.
    let _ = subscriber.receive().map_err(ipc_err("receiving"))?;
    say("ready")?;
    let mut rec = Recorder::new(frames);
    let mut last_frame = Instant::now();
    while !rec.done {
        listener
            .timed_wait(|_| {}, Duration::from_millis(100))
            .map_err(ipc_err("waiting for a frame"))?;
        while let Some(sample) = subscriber.receive().map_err(ipc_err("receiving"))? {
            let now = monotonic_ns();
            let f = sample.payload();
            let published = f.trace.at(Stage::Published).unwrap_or(now);
            rec.record(
                f.trace.seq,
                published,
                now,
                f.rgb(),
                frames::u16_bytes(f.depth()),
            );
            last_frame = Instant::now();
        }
        if last_frame.elapsed() > RECEIVE_TIMEOUT {
            return Err(BenchError::Peer(format!(
                "no frame for {} s after {} of {frames}",
                RECEIVE_TIMEOUT.as_secs(),
                rec.report.received
            )));
        }
    }
    Ok(rec.report)
}

fn receive_socket(path: &Path, frames: u64) -> Result<PeerReport, BenchError> {
    let mut stream =
        UnixStream::connect(path).map_err(io_err(format!("connecting to {}", path.display())))?;
    stream
        .set_read_timeout(Some(RECEIVE_TIMEOUT))
        .map_err(io_err("setting the read timeout"))?;
    say("ready")?;
    let mut rec = Recorder::new(frames);
    let mut buf = vec![0u8; WIRE_MAX_BYTES];
    while !rec.done {
        let mut len = [0u8; 4];
        stream
            .read_exact(&mut len)
            .map_err(io_err("reading a frame length"))?;
        let len = u32::from_le_bytes(len) as usize;
        if len > buf.len() {
            return Err(BenchError::Invalid(format!(
                "frame of {len} bytes announced; at most {} expected",
                buf.len()
            )));
        }
        stream
            .read_exact(&mut buf[..len])
            .map_err(io_err("reading a frame"))?;
        let (wire, _): (WireFrame, usize) =
            bincode::serde::borrow_decode_from_slice(&buf[..len], frames::wire_config())
                .map_err(|e| BenchError::Invalid(format!("decoding a frame: {e}")))?;
        let now = monotonic_ns();
        let published = match wire.stamps_ns[Stage::Published as usize] {
            0 => now,
            t => t,
        };
        rec.record(wire.seq, published, now, wire.rgb, wire.depth);
    }
    Ok(rec.report)
}

#[cfg(test)]
mod tests {
    use super::*;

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
