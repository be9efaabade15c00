//! The control process's loop: each cycle drains its inputs without blocking, steps the
//! controller, commands the robot, publishes the robot state, and about ten times a second a
//! heartbeat. Nothing in a cycle calls the system allocator: our code does not allocate, and
//! iceoryx2's per-sample block comes from [`crate::block_pool`] (the binary's global
//! allocator), which [`ControlLoop::run`] turns on for its thread. The no-allocation test
//! drives [`ControlLoop`].
//!
//! Why this loop is not a `node::Runner` node like camera and perception: the runner sleeps
//! in iceoryx2's `Node::wait`, which takes the signal handler's process-wide lock on every
//! call, and builds each heartbeat's detail as a `String`; a 500 Hz `SCHED_FIFO` loop may do
//! neither. So control uses the scaffold's pieces around its own timed loop: the one config
//! error (`node::config`), the heartbeat builder (allocation-free), the process names, the
//! logging, and SIGINT/SIGTERM as a lock-free flag ([`crate::stop_signal`]).

use crate::block_pool;
use crate::controller::Controller;
use crate::events::Event;
use crate::robot::{Robot, RobotReading};
use crate::stop_signal;
use crate::timing::{CycleStart, LoopStats, Metronome};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use nalgebra::Vector6;
use node::HeartbeatBuilder;
use shm_types::topics::{Alignments, Commands, Heartbeats, RobotStates, TwistCommands};
use shm_types::{
    AlignmentEstimate, Bus, BusError, ControlMode, FixedStr, Heartbeat, Pose, ProcessState,
    RobotState, Stage, SupervisorCommand, Trace, TwistCommand, bus::Ipc, monotonic_ns,
};
use std::fmt::Write as _;

/// The ports of the control process.
pub struct Ports {
    state: Publisher<Ipc, RobotState, ()>,
    heartbeat: Publisher<Ipc, Heartbeat, ()>,
    commands: Subscriber<Ipc, SupervisorCommand, ()>,
    twists: Subscriber<Ipc, TwistCommand, ()>,
    alignments: Subscriber<Ipc, AlignmentEstimate, ()>,
}

impl Ports {
    /// Opens every service the loop uses.
    pub fn open(bus: &Bus) -> Result<Self, BusError> {
        Ok(Self {
            state: bus.publisher::<RobotStates>()?,
            heartbeat: bus.publisher::<Heartbeats>()?,
            commands: bus.subscriber::<Commands>()?,
            twists: bus.subscriber::<TwistCommands>()?,
            alignments: bus.subscriber::<Alignments>()?,
        })
    }
}

/// Formats into a stack buffer, so a heartbeat's detail line needs no heap.
struct StackText {
    buf: [u8; 96],
    len: usize,
}

impl std::fmt::Write for StackText {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        let room = self.buf.len() - self.len;
        let n = s.len().min(room);
        self.buf[self.len..self.len + n].copy_from_slice(&s.as_bytes()[..n]);
        self.len += n;
        Ok(())
    }
}

impl StackText {
    fn new() -> Self {
        Self {
            buf: [0; 96],
            len: 0,
        }
    }

    /// The text, cut at a char boundary.
    fn as_str(&self) -> &str {
        let mut end = self.len;
        while std::str::from_utf8(&self.buf[..end]).is_err() {
            end -= 1;
        }
        std::str::from_utf8(&self.buf[..end]).unwrap_or("")
    }
}

/// `RobotState::applied`: the trace of the estimate the robot commands come from, stamped
/// `Commanded` once, when the first command computed from it reached the robot, and, for a
/// backend with a wire of its own, `WireSent` when that command left on it.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
struct AppliedTrace(Trace, Option<u64>);

impl AppliedTrace {
    /// After a cycle's command: `used` is what the output was computed from (zero = none),
    /// `sent` whether the robot took the command; `wire` the backend's
    /// ([`Robot::last_command`], [`Robot::wire_sent`]).
    fn update(&mut self, used: &Trace, sent: bool, wire: (Option<u64>, Option<(u64, u64)>)) {
        // An estimate is one receipt: the sequence number alone may repeat across restarts.
        let same = used.seq == self.0.seq
            && used.at(Stage::ControlReceived) == self.0.at(Stage::ControlReceived);
        if !same {
            *self = AppliedTrace(*used, None);
        }
        let pending =
            self.0.at(Stage::ControlReceived).is_some() && self.0.at(Stage::Commanded).is_none();
        if pending && sent {
            self.0.stamp(Stage::Commanded);
            self.1 = wire.0;
        }
        if let (Some(first), Some((on_wire, at_ns)), None) =
            (self.1, wire.1, self.0.at(Stage::WireSent))
            && on_wire >= first
        {
            self.0.stamp_at(Stage::WireSent, at_ns);
        }
    }
}

/// The fixed-rate control loop of one process.
pub struct ControlLoop<R: Robot> {
    name: FixedStr<32>,
    beats: HeartbeatBuilder,
    ports: Ports,
    robot: R,
    controller: Controller,
    metronome: Metronome,
    stats: LoopStats,
    seq: u64,
    heartbeat_period_ns: u64,
    next_heartbeat_ns: u64,
    cycles_at_heartbeat: u64,
    last_heartbeat_ns: u64,
    last_cycle_ns: Option<u64>,
    rt_tag: &'static str,
    robot_fault: bool,
    /// The robot's last error while it lasts (the heartbeat's detail leads with it).
    robot_error: Option<crate::robot::RobotError>,
    ipc_fault: bool,
    last_reading: Option<RobotReading>,
    applied: AppliedTrace,
}

impl<R: Robot> ControlLoop<R> {
    /// A loop called `name` at `rate_hz`, heartbeats at `heartbeat_hz`; `rt_tag` says in the
    /// heartbeat detail what real-time treatment the thread got.
    pub fn new(
        name: &str,
        ports: Ports,
        robot: R,
        controller: Controller,
        period_ns: u64,
        heartbeat_hz: f64,
        rt_tag: &'static str,
    ) -> Self {
        let now = monotonic_ns();
        Self {
            name: FixedStr::new(name),
            beats: HeartbeatBuilder::new(name),
            ports,
            robot,
            controller,
            metronome: Metronome::starting_at(period_ns, now + period_ns),
            stats: LoopStats::new(period_ns),
            seq: 0,
            heartbeat_period_ns: (1e9 / heartbeat_hz) as u64,
            next_heartbeat_ns: now,
            cycles_at_heartbeat: 0,
            last_heartbeat_ns: now,
            last_cycle_ns: None,
            rt_tag,
            robot_fault: false,
            robot_error: None,
            ipc_fault: false,
            last_reading: None,
            applied: AppliedTrace::default(),
        }
    }

    /// Timing so far.
    pub fn stats(&self) -> &LoopStats {
        &self.stats
    }

    /// The controller.
    pub fn controller(&mut self) -> &mut Controller {
        &mut self.controller
    }

    /// The robot.
    pub fn robot(&self) -> &R {
        &self.robot
    }

    /// Wakes `spin_ns` before each deadline and spins to it (see [`Metronome::with_spin`]).
    pub fn spin_before_deadline(&mut self, spin_ns: u64) {
        self.metronome = self.metronome.clone().with_spin(spin_ns);
    }

    /// Restarts the schedule from now (after set-up work that took a while).
    pub fn restart_schedule(&mut self) {
        let (period, spin) = (self.metronome.period_ns(), self.metronome.spin_ns());
        self.metronome = Metronome::starting_at(period, monotonic_ns() + period).with_spin(spin);
        self.last_cycle_ns = None;
    }

    /// Sleeps to the next cycle's deadline.
    pub fn wait(&mut self) -> CycleStart {
        self.metronome.wait()
    }

    /// Runs cycles until a shutdown has brought the arm to rest (or `max_cycles` ran), then
    /// publishes a final Stopping heartbeat and stops the robot.
    pub fn run(&mut self, max_cycles: Option<u64>) {
        // Set-up is done: the cycles' small allocations (iceoryx2's per-sample state) come
        // from the block pool when it is the global allocator.
        block_pool::serve_this_thread(true);
        let mut n = 0u64;
        while !self.finished() && max_cycles.is_none_or(|m| n < m) {
            let start = self.wait();
            self.cycle(start);
            n += 1;
        }
        block_pool::serve_this_thread(false);
        let now = monotonic_ns();
        self.publish_heartbeat(now, ProcessState::Stopping);
        self.robot.stop();
    }

    /// The controller has brought the arm to rest after a shutdown, or a shutdown came while
    /// the robot cannot be read: zero was commanded, and no reading will say more.
    fn finished(&self) -> bool {
        self.controller.finished() || (self.controller.stopping() && self.robot_error.is_some())
    }

    fn robot_failed(&mut self, e: crate::robot::RobotError) {
        if !self.robot_fault {
            self.robot_fault = true;
            self.controller.events().send(Event::RobotFault(e));
        }
        self.robot_error = Some(e);
    }

    fn fault(&mut self, what: &'static str) {
        if !self.ipc_fault {
            self.ipc_fault = true;
            self.controller.events().send(Event::Ipc { what });
        }
    }

    fn drain_inputs(&mut self, now: u64) {
        // Commands first: a Halt must act on this cycle's twist.
        loop {
            match self.ports.commands.receive() {
                Ok(Some(sample)) => {
                    let cmd = *sample.payload();
                    drop(sample);
                    if cmd.is_for(self.name.as_str()) {
                        self.controller.handle_command(&cmd, now, &mut self.robot);
                    }
                }
                Ok(None) => break,
                Err(_) => {
                    self.fault("receiving commands failed");
                    break;
                }
            }
        }
        loop {
            match self.ports.twists.receive() {
                Ok(Some(sample)) => self.controller.handle_twist(sample.payload(), now),
                Ok(None) => break,
                Err(_) => {
                    self.fault("receiving twist commands failed");
                    break;
                }
            }
        }
        loop {
            match self.ports.alignments.receive() {
                Ok(Some(sample)) => {
                    // A copy (a few hundred bytes, on the stack) so the receipt can be stamped.
                    let mut est = *sample.payload();
                    drop(sample);
                    est.trace.stamp(Stage::ControlReceived);
                    self.controller.handle_estimate(&est, now);
                }
                Ok(None) => break,
                Err(_) => {
                    self.fault("receiving alignment estimates failed");
                    break;
                }
            }
        }
    }

    /// One cycle that started at `start`.
    pub fn cycle(&mut self, start: CycleStart) {
        self.stats.record(&start);
        let now = start.actual_ns;
        let period_s = self.metronome.period_ns() as f64 * 1e-9;
        // Integrate the time that really passed, within reason: a stall must not fling the arm.
        let dt = self.last_cycle_ns.map_or(period_s, |l| {
            (now.saturating_sub(l) as f64 * 1e-9).min(10.0 * period_s)
        });
        self.last_cycle_ns = Some(now);

        if stop_signal::requested() {
            self.controller.request_shutdown("signal", now);
        }
        let mut trace = Trace::new(self.seq + 1);
        let reading = match self.robot.read() {
            Ok(r) => {
                if self.robot_fault {
                    self.robot_fault = false;
                    self.robot_error = None;
                    self.controller.events().send(Event::RobotRecovered);
                }
                r
            }
            Err(e) => {
                self.robot_failed(e);
                // Unsure of the state: command zero and publish no state; commands (a
                // shutdown) still count and the heartbeat says why.
                let _ =
                    self.robot
                        .command(&Vector6::zeros(), self.controller.gripper_command(), dt);
                self.controller.commanded_rest();
                self.drain_inputs(now);
                self.heartbeat_if_due(now);
                return;
            }
        };
        match reading.measured_ns {
            Some(t) => trace.stamps_ns[Stage::Captured as usize] = t.max(1),
            None => trace.stamp(Stage::Captured),
        }
        self.drain_inputs(now);
        let out = self.controller.step(&reading, now, dt);
        let sent = self.robot.command(&out.twist, out.gripper, dt);
        let wire = (self.robot.last_command(), self.robot.wire_sent());
        self.applied.update(&out.applied, sent.is_ok(), wire);
        if let Err(e) = sent {
            self.robot_failed(e);
            let _ = self.robot.command(&Vector6::zeros(), out.gripper, dt);
        }
        self.last_reading = Some(reading);
        self.publish_state(trace, &reading);
        self.heartbeat_if_due(now);
    }

    fn heartbeat_if_due(&mut self, now: u64) {
        if now >= self.next_heartbeat_ns {
            let state = health(
                self.controller.stopping(),
                self.robot_fault || self.ipc_fault,
                self.controller.mode(),
            );
            self.publish_heartbeat(now, state);
            self.next_heartbeat_ns = now + self.heartbeat_period_ns;
        }
    }

    fn publish_state(&mut self, mut trace: Trace, reading: &RobotReading) {
        let job = self.controller.job();
        self.seq += 1;
        let Ok(sample) = self.ports.state.loan_uninit() else {
            return self.fault("loaning a robot state sample failed");
        };
        trace.stamp(Stage::Published);
        let state = RobotState {
            trace,
            world_from_ee: Pose::from(&reading.world_from_ee),
            ee_from_camera: Pose::from(&self.robot.ee_from_camera()),
            ee_twist: shm_types::convert::twist_array(&reading.ee_twist),
            gripper: reading.gripper,
            gripper_command: self.controller.gripper_command(),
            mode: self.controller.mode(),
            job_id: job.id,
            job_kind: job.kind,
            job_state: job.state,
            job_steps: job.steps,
            job_failure: job.failure,
            applied: self.applied.0,
        };
        if sample.write_payload(state).send().is_err() {
            self.fault("sending the robot state failed");
        }
    }

    fn publish_heartbeat(&mut self, now: u64, state: ProcessState) {
        let elapsed = now.saturating_sub(self.last_heartbeat_ns).max(1) as f64 * 1e-9;
        let rate = (self.stats.cycles() - self.cycles_at_heartbeat) as f64 / elapsed;
        self.cycles_at_heartbeat = self.stats.cycles();
        self.last_heartbeat_ns = now;
        let timing = self.stats.snapshot();
        let job = self.controller.job();
        let mut detail = StackText::new();
        // The robot's error first, short: the 96 bytes must keep the topic it names.
        match self.robot_error {
            Some(crate::robot::RobotError::Communication(what)) => {
                let _ = write!(detail, "{what} | ");
            }
            Some(e) => {
                let _ = write!(detail, "{e} | ");
            }
            None => {}
        }
        let _ = write!(
            detail,
            "{:?} job {} {:?} steps {} | {} spin {} us | p99 {} us, {} missed",
            self.controller.mode(),
            job.id,
            job.state,
            job.steps,
            self.rt_tag,
            self.metronome.spin_ns() / 1000,
            timing.jitter_p99_ns / 1000,
            timing.missed_deadlines
        );
        let Ok(sample) = self.ports.heartbeat.loan_uninit() else {
            return self.fault("loaning a heartbeat sample failed");
        };
        let hb = self.beats.beat(state, rate as f32, timing, detail.as_str());
        if sample.write_payload(hb).send().is_err() {
            self.fault("sending a heartbeat failed");
        }
    }
}

/// The heartbeat's state: a loop held at rest by its watchdog is not doing its job, so the
/// supervisor and operators see `Degraded` (the detail line starts with the mode) rather than a
/// healthy `Running` while the arm waits on stale inputs.
fn health(stopping: bool, faulted: bool, mode: ControlMode) -> ProcessState {
    if stopping {
        ProcessState::Stopping
    } else if faulted || mode == ControlMode::WatchdogStop {
        ProcessState::Degraded
    } else {
        ProcessState::Running
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_watchdog_stop_reports_degraded() {
        assert_eq!(
            health(false, false, ControlMode::WatchdogStop),
            ProcessState::Degraded
        );
        assert_eq!(
            health(false, false, ControlMode::Servo),
            ProcessState::Running
        );
        assert_eq!(
            health(false, true, ControlMode::Idle),
            ProcessState::Degraded
        );
        assert_eq!(
            health(true, true, ControlMode::WatchdogStop),
            ProcessState::Stopping
        );
    }

    fn received(seq: u64, at_ns: u64) -> Trace {
        let mut t = Trace::new(seq);
        t.stamps_ns[Stage::ResultPublished as usize] = at_ns - 10;
        t.stamps_ns[Stage::ControlReceived as usize] = at_ns;
        t
    }

    #[test]
    fn applied_trace_is_stamped_commanded_once_per_estimate() {
        let mut a = AppliedTrace::default();
        a.update(&Trace::default(), true, NO_WIRE);
        assert_eq!(a.0, Trace::default(), "nothing used, nothing stamped");

        let first = received(5, 1_000);
        a.update(&first, false, NO_WIRE);
        assert_eq!(
            a.0.at(Stage::Commanded),
            None,
            "the robot refused the command"
        );
        a.update(&first, true, NO_WIRE);
        let commanded = a.0.at(Stage::Commanded).expect("stamped when sent");
        assert_eq!(a.0.at(Stage::ControlReceived), Some(1_000));
        a.update(&first, true, NO_WIRE);
        assert_eq!(
            a.0.at(Stage::Commanded),
            Some(commanded),
            "only the first command"
        );

        // The same sequence number received again (a restarted producer) is a new estimate.
        std::thread::sleep(std::time::Duration::from_millis(1));
        a.update(&received(5, 2_000), true, NO_WIRE);
        assert!(a.0.at(Stage::Commanded).unwrap() > commanded);
        assert_eq!(a.0.at(Stage::ControlReceived), Some(2_000));

        a.update(&Trace::default(), true, NO_WIRE);
        assert_eq!(a.0, Trace::default(), "no estimate in use: all zero");
        assert_eq!(a.0.at(Stage::WireSent), None, "no wire, no stamp");
    }

    const NO_WIRE: (Option<u64>, Option<(u64, u64)>) = (None, None);

    /// Over a wire of its own, the estimate's first command is stamped `WireSent` when the
    /// wire says that command (or a later one) went out, at the time it says, once.
    #[test]
    fn applied_trace_is_stamped_wire_sent_when_its_command_left() {
        let mut a = AppliedTrace::default();
        let first = received(5, 1_000);
        // Command 7 used the estimate first; the wire has sent up to 6.
        a.update(&first, true, (Some(7), Some((6, 50))));
        assert!(a.0.at(Stage::Commanded).is_some());
        assert_eq!(a.0.at(Stage::WireSent), None);
        a.update(&first, true, (Some(8), Some((7, 90))));
        assert_eq!(a.0.at(Stage::WireSent), Some(90));
        a.update(&first, true, (Some(9), Some((9, 130))));
        assert_eq!(a.0.at(Stage::WireSent), Some(90), "once per estimate");
        // A new estimate waits for its own command.
        a.update(&received(6, 2_000), true, (Some(10), Some((9, 150))));
        assert_eq!(a.0.at(Stage::WireSent), None);
    }
}
