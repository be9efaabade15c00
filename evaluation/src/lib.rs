//! The evaluation harness of DINOBot-rs: measurements that print figures and write JSON,
//! never pass or fail the product. `supervisor bench ...` and `supervisor profile` dispatch
//! here.
//!
//! - [`bench`]: transport, perception timing, single-shot and closed-loop alignment, and the
//!   Python comparison.
//! - [`tabletop`]: the paper's tabletop protocol in simulated time, DINOBot against VINN, and
//!   retrieval accuracy.
//! - [`profile`]: the latency profile's workload, recorder, report and plots.
//! - [`scenario`]: rendered alignment trials with known ground truth, for tests and benches.
//! - [`visualize`]: matched pairs drawn over two views.

pub mod bench;
pub mod machine;
pub mod profile;
pub mod scenario;
pub mod tabletop;
pub mod visualize;
