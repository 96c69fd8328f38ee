//! The run loop's operator side: the controller's state for the operator, attach and
//! detach told to the controller, the operator's resume, and which events it hears.

use super::*;

impl<D: Driver, X> Loop<D, X> {
    /// The controller's state for its operator (sent on change and at 1 Hz).
    pub(super) fn publish(&self, step: &Step, hold: Option<HoldKind>) {
        if self.operator.is_none() {
            return;
        }
        let stop = self.latch.get();
        let engaging = crate::robot::retarget::Flag::Engaging.as_str();
        let age = self.driver.state_age_us(now_us()).map(|a| a / 1000);
        self.desk.publish(|s| {
            s.connected = true;
            s.engaged = !step.command.status.iter().any(|f| f == engaging);
            s.estopped = stop.is_some();
            s.estop_reason = stop.map(|s| s.reason);
            s.holding = hold.is_some();
            s.tracking = self.tracking;
            s.state_age_ms = age;
        });
    }

    /// Tells the controller who attached or detached.
    pub(super) fn operator_changed(&mut self, now: Option<OperatorInfo>) -> Result<(), Stop> {
        if now == self.operator {
            return Ok(());
        }
        if let Some(old) = self.operator.take() {
            self.event(SessionEvent::OperatorDetached {
                operator: old.name(),
                reason: match &now {
                    Some(n) => format!("taken over by {}", n.name()),
                    None => "detached".to_string(),
                },
            })?;
        }
        if let Some(new) = now {
            self.event(SessionEvent::OperatorAttached {
                operator: new.name(),
            })?;
            self.operator = Some(new);
        }
        Ok(())
    }

    /// The operator's resume: the controller's checks, the refusal told to the operator.
    pub(super) fn operator_request(&mut self, r: Option<OperatorRequest>) -> Result<(), Stop> {
        match r {
            // The desk outlives the loop; never here.
            None => Ok(()),
            Some(OperatorRequest::Resume) => {
                if let Err(message) = self.resume()? {
                    self.desk
                        .send(OperatorOutput::Rejected { tag: None, message });
                }
                Ok(())
            }
        }
    }
}

/// Whether the operator hears of a session event: not the controller's own rejections,
/// nor its takeover (the operator is told the controller left), nor its own attach.
pub(super) fn for_operator(e: &SessionEvent) -> bool {
    match e {
        SessionEvent::InputRejected { .. }
        | SessionEvent::TakenOver { .. }
        | SessionEvent::OperatorAttached { .. }
        | SessionEvent::OperatorDetached { .. } => false,
        SessionEvent::TrackingLost
        | SessionEvent::TrackingFound
        | SessionEvent::Watchdog
        | SessionEvent::EStop { .. }
        | SessionEvent::Resumed
        | SessionEvent::Shutdown
        | SessionEvent::TrackingError { .. }
        | SessionEvent::IdleTimeout
        | SessionEvent::Engaged => true,
    }
}

/// Why the controller's own input is refused while an operator is attached.
pub(super) fn refused_while_attached(o: &OperatorInfo) -> String {
    format!(
        "input: {} is attached and drives the robot; this stream's frames and keypoints are refused until it detaches (e-stops still work)",
        o.name()
    )
}
