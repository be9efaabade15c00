//! Every service of the system, with its name and QoS, defined once.
//!
//! A [`Topic`] ties a payload type to a service name suffix and the settings every opener must
//! use; [`crate::Bus`] is the only code that turns one into an iceoryx2 service.

use crate::payloads::*;
use core::fmt::Debug;
use iceoryx2::prelude::ZeroCopySend;

/// A publish-subscribe service of the pipeline.
pub trait Topic {
    /// The payload type.
    type Payload: Debug + ZeroCopySend + 'static;
    /// Name below the bus namespace, e.g. `camera/frames`.
    const NAME: &'static str;
    /// Samples a late subscriber receives on connecting.
    const HISTORY: usize;
    /// Samples buffered per subscriber; with safe overflow the oldest is dropped.
    const BUFFER: usize;
    /// Samples a subscriber may hold at once.
    const MAX_BORROWED: usize;
    /// Publishers allowed.
    const MAX_PUBLISHERS: usize;
    /// Subscribers allowed.
    const MAX_SUBSCRIBERS: usize;
}

/// Upper bound on processes attached to any one service.
pub const MAX_NODES: usize = 32;

macro_rules! topic {
    ($(#[$doc:meta])* $name:ident, $payload:ty, $path:literal,
     history = $h:expr, buffer = $b:expr, borrowed = $br:expr,
     publishers = $p:expr, subscribers = $s:expr) => {
        $(#[$doc])*
        pub struct $name;
        impl Topic for $name {
            type Payload = $payload;
            const NAME: &'static str = $path;
            const HISTORY: usize = $h;
            const BUFFER: usize = $b;
            const MAX_BORROWED: usize = $br;
            const MAX_PUBLISHERS: usize = $p;
            const MAX_SUBSCRIBERS: usize = $s;
        }
    };
}

topic!(
    /// RGB-D frames from the camera. Small buffer: consumers want the newest frame, not a
    /// backlog, and each slot is 1.5 MB of shared memory.
    Frames, RgbdFrame, "camera/frames",
    history = 0, buffer = 2, borrowed = 2, publishers = 2, subscribers = 6
);
topic!(
    /// Robot state, every control cycle. History 1 so a late subscriber sees a pose at once.
    RobotStates, RobotState, "robot/state",
    history = 1, buffer = 8, borrowed = 2, publishers = 2, subscribers = 16
);
topic!(
    /// External end-effector velocity commands for the control loop.
    TwistCommands, TwistCommand, "control/twist",
    history = 0, buffer = 8, borrowed = 2, publishers = 4, subscribers = 4
);
topic!(
    /// Alignment estimates from perception.
    Alignments, AlignmentEstimate, "perception/alignment",
    history = 1, buffer = 8, borrowed = 2, publishers = 2, subscribers = 8
);
topic!(
    /// CLS embeddings of live frames, for retrieval.
    Embeddings, Embedding, "perception/embedding",
    history = 1, buffer = 4, borrowed = 2, publishers = 2, subscribers = 8
);
topic!(
    /// Heartbeats of every process.
    Heartbeats, Heartbeat, "heartbeat",
    history = 0, buffer = 64, borrowed = 4, publishers = 16, subscribers = 8
);
topic!(
    /// Commands from the supervisor and tools to the processes. Deep buffer: commands are
    /// rare and must not be dropped.
    Commands, SupervisorCommand, "supervisor/command",
    history = 0, buffer = 32, borrowed = 4, publishers = 8, subscribers = 16
);
