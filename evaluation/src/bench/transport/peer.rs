//! The receiving end of `bench transport` (`bench transport-peer`, started by it): takes the
//! frames on one transport, reads every pixel into a checksum, and reports the latencies.

use super::{PeerMode, PeerReport, RECEIVE_TIMEOUT};
use crate::bench::frames::{self, TestImages, WIRE_MAX_BYTES, WireFrame};
use crate::bench::{BenchError, io_err, ipc_err};
use shm_types::topics::Frames;
use shm_types::wait::{WaitPolicy, Waiter};
use shm_types::{Bus, Stage, monotonic_ns};
use std::io::{Read, Write};
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::time::{Duration, Instant};

/// Books received frames against what was sent.
pub(super) struct Recorder {
    /// Whether the wait for the frames being booked ended while spinning.
    caught: bool,
    images: TestImages,
    frames: u64,
    pub(super) report: PeerReport,
    pub(super) done: bool,
}

impl Recorder {
    pub(super) fn new(frames: u64) -> Self {
        Self {
            caught: false,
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
    pub(super) fn record(
        &mut self,
        seq: u64,
        published_ns: u64,
        now_ns: u64,
        rgb: &[u8],
        depth: &[u8],
    ) {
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
        if self.caught {
            r.caught_latency_ns
                .push(now_ns.saturating_sub(published_ns));
        }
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
    let waiter = Waiter::new(mode.policy());
    let report = match (mode.is_shm(), bus, socket) {
        (true, Some(ns), _) => receive_shm(ns, frames, waiter)?,
        (false, _, Some(path)) => receive_socket(path, frames, waiter)?,
        (true, None, _) => return Err(BenchError::Invalid("shm peer needs --bus".into())),
        (false, _, None) => {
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

fn receive_shm(ns: &str, frames: u64, mut waiter: Waiter) -> Result<PeerReport, BenchError> {
    let bus = Bus::with_namespace("bench_receiver", ns, false)?;
    let subscriber = bus.subscriber::<Frames>()?;
    let listener = bus.listener::<Frames>()?;
    // A subscriber connects inside receive(): do that before telling the sender to start.
    let _ = subscriber.receive().map_err(ipc_err("receiving"))?;
    say("ready")?;
    let mut rec = Recorder::new(frames);
    let mut last_frame = Instant::now();
    while !rec.done {
        let caught_before = waiter.caught_spinning;
        // The pipeline's own wait (perception takes camera frames this way): blocking in
        // the listener, or spin-then-block with ppoll's precise timeouts.
        waiter
            .wait_for_samples(&subscriber, &listener, Duration::from_millis(100))
            .map_err(|e| BenchError::Peer(format!("waiting for a frame: {e}")))?;
        rec.caught = waiter.caught_spinning > caught_before;
        while let Some(sample) = subscriber.receive().map_err(ipc_err("receiving"))? {
            let now = monotonic_ns();
            waiter.arrived(now);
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
        rec.report.spun_ns = waiter.spun_ns;
        rec.report.caught_spinning = waiter.caught_spinning;
        rec.report.waits = waiter.caught_spinning + waiter.caught_otherwise;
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

fn receive_socket(path: &Path, frames: u64, mut waiter: Waiter) -> Result<PeerReport, BenchError> {
    let mut stream =
        UnixStream::connect(path).map_err(io_err(format!("connecting to {}", path.display())))?;
    // Non-blocking reads: every wait goes through the waiter, as on the zero-copy side.
    stream
        .set_nonblocking(true)
        .map_err(io_err("setting the socket non-blocking"))?;
    say("ready")?;
    let mut rec = Recorder::new(frames);
    let mut buf = vec![0u8; WIRE_MAX_BYTES];
    // Inside a frame the reader blocks while the sender writes, as a blocking read would:
    // spinning there would take the core the sender needs (zero-copy has no such wait).
    let mut inside = Waiter::new(WaitPolicy::Block);
    while !rec.done {
        let mut len = [0u8; 4];
        let caught_before = waiter.caught_spinning;
        if !waiter.wait(
            RECEIVE_TIMEOUT,
            || readable(&stream, 0),
            |d| readable(&stream, d.as_nanos() as i64).map(drop),
        )? {
            return Err(BenchError::Peer(format!(
                "no frame for {} s after {} of {frames}",
                RECEIVE_TIMEOUT.as_secs(),
                rec.report.received
            )));
        }
        waiter.arrived(monotonic_ns());
        rec.caught = waiter.caught_spinning > caught_before;
        read_full(&mut stream, &mut len, &mut inside)?;
        let len = u32::from_le_bytes(len) as usize;
        if len > buf.len() {
            return Err(BenchError::Invalid(format!(
                "frame of {len} bytes announced; at most {} expected",
                buf.len()
            )));
        }
        read_full(&mut stream, &mut buf[..len], &mut inside)?;
        let (wire, _): (WireFrame, usize) =
            bincode::serde::borrow_decode_from_slice(&buf[..len], frames::wire_config())
                .map_err(|e| BenchError::Invalid(format!("decoding a frame: {e}")))?;
        let now = monotonic_ns();
        let published = match wire.stamps_ns[Stage::Published as usize] {
            0 => now,
            t => t,
        };
        rec.record(wire.seq, published, now, wire.rgb, wire.depth);
        rec.report.spun_ns = waiter.spun_ns + inside.spun_ns;
        rec.report.caught_spinning = waiter.caught_spinning;
        rec.report.waits = waiter.caught_spinning + waiter.caught_otherwise;
    }
    Ok(rec.report)
}

/// Whether `stream` has bytes to read, waiting up to `timeout_ns` (0: just look).
fn readable(stream: &UnixStream, timeout_ns: i64) -> Result<bool, BenchError> {
    poll_readable(stream.as_raw_fd(), timeout_ns)
}

/// Whether descriptor `fd` is readable, waiting up to `timeout_ns` (0: just look).
fn poll_readable(fd: i32, timeout_ns: i64) -> Result<bool, BenchError> {
    let mut fd = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: timeout_ns / 1_000_000_000,
        tv_nsec: timeout_ns % 1_000_000_000,
    };
    // SAFETY: one valid pollfd and a valid timespec for the duration of the call.
    let n = unsafe { libc::ppoll(&mut fd, 1, &ts, std::ptr::null()) };
    if n < 0 {
        let e = std::io::Error::last_os_error();
        if e.kind() == std::io::ErrorKind::Interrupted {
            return Ok(false);
        }
        return Err(io_err("polling the socket")(e));
    }
    Ok(n > 0)
}

/// Fills `buf` from the non-blocking `stream`, waiting through `waiter` whenever the
/// sender has not written the next bytes yet.
fn read_full(
    stream: &mut UnixStream,
    buf: &mut [u8],
    waiter: &mut Waiter,
) -> Result<(), BenchError> {
    let mut got = 0;
    while got < buf.len() {
        match stream.read(&mut buf[got..]) {
            Ok(0) => {
                return Err(BenchError::Peer(
                    "the sender closed the socket mid-frame".into(),
                ));
            }
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                let came = waiter.wait(
                    RECEIVE_TIMEOUT,
                    || readable(stream, 0),
                    |d| readable(stream, d.as_nanos() as i64).map(drop),
                )?;
                if !came {
                    return Err(BenchError::Peer(format!(
                        "no byte for {} s inside a frame",
                        RECEIVE_TIMEOUT.as_secs()
                    )));
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(io_err("reading a frame")(e)),
        }
    }
    Ok(())
}
