//! The trace header: a sequence number plus one monotonic stamp per pipeline stage, so latency
//! can be profiled end to end from the payloads themselves.

use iceoryx2::prelude::*;

/// Stages a payload (or the frame it derives from) can pass. The numeric value is the slot in
/// [`Trace::stamps_ns`]; new stages take the spare slots so the layout never changes.
#[repr(usize)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// The sensor (or renderer) produced the data.
    Captured = 0,
    /// The producer handed the sample to iceoryx2.
    Published = 1,
    /// A consumer took it out of iceoryx2.
    Received = 2,
    /// The consumer finished its work on it (perception: features and fit done).
    Processed = 3,
    /// A derived payload (e.g. an alignment estimate) was published.
    ResultPublished = 4,
    /// The control loop picked the derived payload up.
    ControlReceived = 5,
    /// The control loop sent the first command that used it to the robot.
    Commanded = 6,
    /// A frame that came over ROS 2 (`camera.source = "ros2"`) was taken off the DDS wire by
    /// the camera process: `Captured` to here is the sensor's driver and the wire.
    WireReceived = 7,
    /// The first twist computed from the payload left control on the ROS 2 wire
    /// (`control.backend = "ros2"`): `Commanded` to here is control's hand-off to its DDS
    /// thread and the write.
    WireSent = 8,
}

/// Number of stamp slots; more than the stages in use so stages can be added later.
pub const TRACE_SLOTS: usize = 12;

/// Sequence number and per-stage CLOCK_MONOTONIC stamps (0 = stage not reached).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
pub struct Trace {
    /// Per-producer sequence number, starting at 1 and strictly increasing.
    pub seq: u64,
    /// Stamp of each [`Stage`], indexed by its value.
    pub stamps_ns: [u64; TRACE_SLOTS],
}

impl Default for Trace {
    fn default() -> Self {
        Self::new(0)
    }
}

impl Trace {
    /// A fresh trace with no stage stamped.
    pub const fn new(seq: u64) -> Self {
        Self {
            seq,
            stamps_ns: [0; TRACE_SLOTS],
        }
    }

    /// Records `stage` at the current monotonic time.
    pub fn stamp(&mut self, stage: Stage) {
        self.stamps_ns[stage as usize] = crate::monotonic_ns();
    }

    /// Records `stage` at `at_ns` (CLOCK_MONOTONIC), a moment another thread measured.
    pub fn stamp_at(&mut self, stage: Stage, at_ns: u64) {
        self.stamps_ns[stage as usize] = at_ns.max(1);
    }

    /// The stamp of `stage`, if it was reached.
    pub fn at(&self, stage: Stage) -> Option<u64> {
        match self.stamps_ns[stage as usize] {
            0 => None,
            t => Some(t),
        }
    }

    /// Nanoseconds from `from` to `to`, when both were stamped.
    pub fn span_ns(&self, from: Stage, to: Stage) -> Option<u64> {
        Some(self.at(to)?.saturating_sub(self.at(from)?))
    }
}
