//! The servo job: taking in alignment estimates, the twist towards the newest estimate's
//! target, and the rules that end a servo that cannot claim.

use super::*;

#[derive(Debug)]
pub(super) struct ServoJob {
    pub(super) goal_id: u64,
    pub(super) dof: Dof,
    pub(super) started_ns: u64,
    pub(super) target: Option<Isometry3<f64>>,
    pub(super) watchdog: Watchdog,
    pub(super) last_seq: u64,
    pub(super) converging: bool,
    /// The target came from an estimate that may converge: servo on it with the refined law.
    pub(super) refined: bool,
    /// The target came from an estimate that ends the servo once the arm rests at it.
    pub(super) ends_at_target: bool,
    /// Since when the arm has rested at the target with estimates fresh, see [`Self::rested_s`].
    pub(super) rest: Option<Rest>,
    /// Estimates applied in a row that could settle the servo (`servo.settle_estimates`).
    pub(super) settle_run: u32,
    /// Since when refined estimates have come with none confident, ns (`servo.unsure_s`).
    pub(super) unsure_since_ns: Option<u64>,
    /// Since when every estimate for this goal has been invalid, ns (`servo.blind_s`).
    pub(super) blind_since_ns: Option<u64>,
    /// Since when every otherwise usable estimate has asked for a move beyond
    /// `servo.max_correction_m`, ns (ended after `servo.blind_s` too).
    pub(super) out_of_reach_since_ns: Option<u64>,
    /// Since when every applied estimate has put the target outside the workspace box, ns
    /// (ended after `servo.blind_s` too: the arm rests clamped at the box's face).
    pub(super) outside_since_ns: Option<u64>,
}

/// Why an otherwise usable estimate is ignored as an outlier.
const TOO_LARGE: &str = "correction larger than control.servo.max_correction_m";

/// The arm came to rest at `target` at `since_ns`.
#[derive(Debug, Clone, Copy)]
pub(super) struct Rest {
    pub(super) since_ns: u64,
    pub(super) target: Isometry3<f64>,
}

impl ServoJob {
    /// How long the arm has rested at the target, seconds, counting only while `fresh`
    /// estimates arrive (a perception restart holds the arm without being a stall). The count
    /// restarts when the arm moves, leaves the target, or a new target lies beyond
    /// [`ServoConfig::at_target`] of the one it came to rest at.
    fn rested_s(
        &mut self,
        servo: &ServoConfig,
        current: &Isometry3<f64>,
        (settled, fresh): (bool, bool),
        now_ns: u64,
    ) -> f64 {
        let resting_at = self
            .target
            .filter(|t| settled && fresh && servo.at_target(current, t));
        self.rest = match (self.rest, resting_at) {
            (_, None) => None,
            (Some(rest), Some(t)) if servo.at_target(&rest.target, &t) => Some(rest),
            (_, Some(target)) => Some(Rest {
                since_ns: now_ns,
                target,
            }),
        };
        self.rest
            .map_or(0.0, |r| now_ns.saturating_sub(r.since_ns) as f64 * 1e-9)
    }

    /// The first give-up rule that holds after `steps` estimates and `rested_s` at rest, in
    /// the order they are reported when several do.
    fn give_up(
        &self,
        servo: &ServoConfig,
        steps: u32,
        rested_s: f64,
        now_ns: u64,
    ) -> Option<JobFailure> {
        let seconds_since = |t: u64| now_ns.saturating_sub(t) as f64 * 1e-9;
        let lasted = |since: Option<u64>, limit_s: f64| {
            limit_s > 0.0 && since.is_some_and(|t| seconds_since(t) >= limit_s)
        };
        [
            (
                seconds_since(self.started_ns) > servo.timeout_s,
                JobFailure::ServoTimeout,
            ),
            (steps >= servo.max_steps, JobFailure::ServoMaxSteps),
            (
                servo.stall_s > 0.0 && rested_s >= servo.stall_s,
                JobFailure::Stalled,
            ),
            (
                lasted(self.unsure_since_ns, servo.unsure_s),
                JobFailure::Unsure,
            ),
            (
                lasted(self.blind_since_ns, servo.blind_s),
                JobFailure::Blind,
            ),
            (
                lasted(self.out_of_reach_since_ns, servo.blind_s),
                JobFailure::OutOfReach,
            ),
            (
                lasted(self.outside_since_ns, servo.blind_s),
                JobFailure::OutsideWorkspace,
            ),
        ]
        .into_iter()
        .find_map(|(ended, why)| ended.then_some(why))
    }
}

impl Controller {
    fn ignore_estimate(&mut self, reason: &'static str) {
        if self.ignore_reason != Some(reason) {
            self.ignore_reason = Some(reason);
            self.events.send(Event::EstimateIgnored { reason });
        }
    }

    /// Takes in an alignment estimate (used while servoing). Its trace should carry
    /// `ControlReceived` (the process loop stamps it on receipt); `now_ns` stands in if not.
    pub fn handle_estimate(&mut self, est: &AlignmentEstimate, now_ns: u64) {
        let servo = &self.cfg.servo;
        let Job::Servo(job) = &mut self.job else {
            return;
        };
        if est.trace.seq != 0 && est.trace.seq == job.last_seq {
            return;
        }
        let captured = est.trace.at(Stage::Captured).unwrap_or(now_ns);
        let finite = est.camera_delta.is_finite() && est.world_from_camera.is_finite();
        let world_from_camera = est.world_from_camera.to_isometry();
        let target = servo_target(
            &world_from_camera,
            &est.camera_delta.to_isometry(),
            &self.ee_from_camera,
            job.dof,
        );
        // The step is the move this servo will actually make (in 4-DOF, roll and pitch
        // errors it cannot correct do not count against convergence).
        let captured_ee = world_from_camera * self.ee_from_camera.inverse();
        let (step_m, step_rad) = correction_size(&(captured_ee.inverse() * target));
        let reason = if est.goal_id != job.goal_id {
            Some("they are for another goal")
        } else if est.status != EstimateStatus::Valid {
            Some(estimate_status_reason(est.status))
        } else if !finite {
            Some("non-finite pose")
        } else if captured < job.started_ns {
            Some("captured before the servo started")
        } else if est.confidence.is_nan() || est.confidence < servo.min_confidence {
            Some("confidence below control.servo.min_confidence")
        } else if step_m > servo.max_correction_m {
            Some(TOO_LARGE)
        } else {
            None
        };
        if est.goal_id == job.goal_id
            && est.status != EstimateStatus::Valid
            && captured >= job.started_ns
        {
            job.blind_since_ns = job.blind_since_ns.or(Some(now_ns));
        }
        if reason == Some(TOO_LARGE) {
            job.out_of_reach_since_ns = job.out_of_reach_since_ns.or(Some(now_ns));
        }
        if let Some(reason) = reason {
            return self.ignore_estimate(reason);
        }
        job.blind_since_ns = None;
        job.out_of_reach_since_ns = None;
        let inside = self.limiter.limits().contains(&target.translation.vector);
        job.outside_since_ns = if inside {
            None
        } else {
            job.outside_since_ns.or(Some(now_ns))
        };
        job.last_seq = est.trace.seq;
        job.target = Some(target);
        self.estimate_trace = est.trace;
        if est.trace.at(Stage::ControlReceived).is_none() {
            self.estimate_trace.stamps_ns[Stage::ControlReceived as usize] = now_ns;
        }
        job.refined = servo.may_converge_on(est.stage, est.confidence);
        job.settle_run = if servo.may_settle_on(est.stage, step_m, step_rad, est.residual_m as f64)
        {
            job.settle_run.saturating_add(1)
        } else {
            0
        };
        job.unsure_since_ns = match servo.unsure_count(est.stage, est.confidence) {
            UnsureCount::Restart => None,
            UnsureCount::Run => job.unsure_since_ns.or(Some(now_ns)),
            UnsureCount::Keep => job.unsure_since_ns,
        };
        job.ends_at_target = servo.claims_convergence_at_target(
            est.stage,
            est.confidence,
            step_m,
            step_rad,
            est.residual_m as f64,
        );
        job.converging = servo.claims_convergence(
            est.stage,
            est.confidence,
            step_m,
            step_rad,
            est.residual_m as f64,
        );
        job.watchdog.feed(produced_at(
            &est.trace,
            [Stage::ResultPublished, Stage::Processed],
            now_ns,
        ));
        self.status.steps += 1;
        self.ignore_reason = None;
    }

    /// Visual servoing towards the newest estimate's target, while estimates are fresh;
    /// converged once the estimates say so (or the target is reached) and the arm has settled.
    pub(super) fn servo(&mut self, reading: &RobotReading, now_ns: u64) -> Vector6<f64> {
        let Job::Servo(job) = &mut self.job else {
            return Vector6::zeros();
        };
        let f = job.watchdog.check(now_ns);
        if !f.usable() {
            // A perception restart is not unsureness: the count starts over once
            // estimates flow again, as the stall's does.
            job.unsure_since_ns = None;
        }
        let timeout_ns = job.watchdog.timeout_ns();
        let current = reading.world_from_ee;
        let target = job.target;
        let servo = &self.cfg.servo;
        let arrived = job.ends_at_target && target.is_some_and(|t| servo.at_target(&current, &t));
        let settled = is_settled(reading);
        let converged = (job.converging || arrived) && settled;
        let rested_s = job.rested_s(servo, &current, (settled, f.usable()), now_ns);
        let settle =
            servo.settle_estimates > 0 && job.settle_run >= servo.settle_estimates && settled;
        let give_up = job.give_up(servo, self.status.steps, rested_s, now_ns);
        let refined = job.refined;
        self.watch(f, "alignment estimates", timeout_ns);
        if converged {
            // Stopping here is this estimate's doing too.
            self.used_trace = self.estimate_trace;
            self.finish(Ok(()));
            return Vector6::zeros();
        }
        if settle {
            self.used_trace = self.estimate_trace;
            self.finish_settled();
            return Vector6::zeros();
        }
        if let Some(why) = give_up {
            self.finish(Err(why));
            return Vector6::zeros();
        }
        match (f.usable(), target) {
            (true, Some(target)) => {
                self.mode = ControlMode::Servo;
                self.used_trace = self.estimate_trace;
                let law = if refined {
                    &self.servo_refined_law
                } else {
                    &self.servo_law
                };
                law.twist(&current, &target)
            }
            (true, None) => {
                self.mode = ControlMode::Servo;
                Vector6::zeros()
            }
            (false, _) => {
                self.mode = ControlMode::WatchdogStop;
                Vector6::zeros()
            }
        }
    }
}
