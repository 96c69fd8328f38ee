//! The run loop with an operator attached: its inputs drive the session, the controller's
//! are refused, its results, events and the controller's state reach it, its stop and
//! resume act like the controller's.

use super::*;
use crate::teleop::operator::{AttachRequest, OperatorOutput};

fn attach(r: &Rig, client_id: &str, take_over: bool) -> crate::teleop::operator::Attached {
    r.desk
        .attach(&AttachRequest {
            client_id,
            take_over,
        })
        .unwrap()
}

fn received(rx: &mut mpsc::Receiver<OperatorOutput>) -> Vec<OperatorOutput> {
    let mut v = Vec::new();
    while let Ok(o) = rx.try_recv() {
        v.push(o);
    }
    v
}

#[tokio::test(start_paused = true)]
async fn the_operator_drives_the_session_and_the_controller_is_refused() {
    let mut r = rig(config(), 10_000, true);
    tokio::time::sleep(Duration::from_millis(5)).await;
    let mut op = attach(&r, "station-1", false);
    let port = op.port();
    tokio::time::sleep(Duration::from_millis(5)).await;
    let out = drain(&mut r.out);
    assert!(
        events(&out).iter().any(|e| matches!(e,
            SessionEvent::OperatorAttached { operator } if operator.contains("station-1"))),
        "the controller is told: {:?}",
        events(&out)
    );
    // The controller's own input is refused (it changes nothing), the operator's drives.
    let handle_put = Handle::<String> {
        mailbox: r.mailbox.clone(),
        control: r.control.clone(),
        latch: r.latch.clone(),
        desk: r.desk.clone(),
    }
    .put(input(1002));
    assert!(handle_put.unwrap_err().contains("station-1"));
    let tag = port.submit(input(1003)).unwrap();
    tokio::time::sleep(Duration::from_millis(30)).await;
    let results: Vec<_> = received(&mut op.outputs)
        .into_iter()
        .filter_map(|o| match o {
            OperatorOutput::Result { tag, step } => Some((tag, step.capture_us)),
            _ => None,
        })
        .collect();
    assert_eq!(results, vec![(tag, 1003)], "one result per perceived input");
    let controller_saw = steps(&drain(&mut r.out))
        .iter()
        .any(|s| s.capture_us == 1003);
    assert!(
        controller_saw,
        "the controller's stream carries the command"
    );
    assert!(!r.calls.lock().unwrap().iter().any(|c| c.1 == Some(1002)));
    // Detaching tells the controller, and its inputs drive again.
    drop(op);
    tokio::time::sleep(Duration::from_millis(5)).await;
    assert!(events(&drain(&mut r.out))
        .iter()
        .any(|e| matches!(e, SessionEvent::OperatorDetached { .. })));
    r.mailbox.put(input(1004));
    tokio::time::sleep(Duration::from_millis(30)).await;
    assert!(r.calls.lock().unwrap().iter().any(|c| c.1 == Some(1004)));
    r.task.abort();
}

#[tokio::test(start_paused = true)]
async fn one_operator_at_a_time_and_a_takeover_tells_the_first() {
    let r = rig(config(), 10_000, true);
    let mut first = attach(&r, "a", false);
    let refused = r
        .desk
        .attach(&AttachRequest {
            client_id: "b",
            take_over: false,
        })
        .err()
        .unwrap();
    assert!(refused.to_string().contains("\"a\""), "{refused}");
    let second = attach(&r, "b", true);
    assert!(first.displaced.is_cancelled());
    let told = received(&mut first.outputs);
    assert!(
        told.iter()
            .any(|o| matches!(o, OperatorOutput::TakenOver { by } if by.contains("\"b\""))),
        "{told:?}"
    );
    // The first one's inputs drive nothing now; its late drop does not detach the second.
    assert!(first.port().submit(input(1001)).is_err());
    drop(first);
    assert_eq!(r.desk.operator().unwrap().client_id, "b");
    drop(second);
    r.task.abort();
}

#[tokio::test(start_paused = true)]
async fn the_operators_stop_latches_and_its_resume_has_the_controllers_checks() {
    let mut r = rig(config(), 10_000, false);
    let mut op = attach(&r, "op", false);
    let port = op.port();
    tokio::time::sleep(Duration::from_millis(5)).await;
    assert!(port.estop("operator button", None));
    tokio::time::sleep(Duration::from_millis(20)).await;
    let calls = r.calls.lock().unwrap().clone();
    assert_eq!(calls.last().unwrap().2, Some(HoldKind::EStop));
    // This driver refuses resumes (no fresh measured state): the operator is told why.
    port.resume().unwrap();
    tokio::time::sleep(Duration::from_millis(5)).await;
    let told = received(&mut op.outputs);
    assert!(told.iter().any(|o| matches!(o,
        OperatorOutput::Event(SessionEvent::EStop { reason }) if reason == "operator button")));
    assert!(told.iter().any(|o| matches!(o,
        OperatorOutput::Rejected { tag: None, message } if message.contains("no fresh state"))));
    assert!(told.iter().any(|o| matches!(o,
        OperatorOutput::Controller(s) if s.estopped && s.holding && s.connected)));
    assert!(r.latch.get().is_some(), "still latched");
    drain(&mut r.out);
    r.task.abort();
}

#[tokio::test(start_paused = true)]
async fn operator_silence_holds_and_the_controllers_end_is_told_at_once() {
    let r = rig(config(), 10_000, true);
    let mut op = attach(&r, "op", false);
    let port = op.port();
    port.submit(input(1001)).unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let calls = r.calls.lock().unwrap().clone();
    assert_eq!(calls.last().unwrap().2, Some(HoldKind::Watchdog));
    assert!(received(&mut op.outputs)
        .iter()
        .any(|o| matches!(o, OperatorOutput::Event(SessionEvent::Watchdog))));
    r.control.send(Control::Closed(None)).await.unwrap();
    assert_eq!(r.task.await.unwrap(), Ended::ClientLeft);
    let told = received(&mut op.outputs);
    assert!(
        matches!(told.first(), Some(OperatorOutput::ControllerLeft)),
        "{told:?}"
    );
    assert!(told
        .iter()
        .any(|o| matches!(o, OperatorOutput::Controller(s) if !s.connected)));
    // Still attached, for the next controller; inputs meanwhile are refused.
    assert!(r.desk.operator().is_some());
    assert!(port
        .submit(input(1002))
        .unwrap_err()
        .to_string()
        .contains("no controller"));
}

#[tokio::test(start_paused = true)]
async fn an_operator_that_does_not_read_is_detached() {
    let r = rig(config(), 100_000, true);
    let op = attach(&r, "slow", false);
    let port = op.port();
    // Results and states pile up unread: well past the channel's capacity.
    for i in 0..200u64 {
        port.submit(input(1001 + i * 1000 % 900_000)).ok();
        tokio::time::sleep(Duration::from_millis(10)).await;
        if r.desk.operator().is_none() {
            break;
        }
    }
    assert!(r.desk.operator().is_none(), "detached");
    assert!(port.submit(input(5)).is_err());
    r.task.abort();
}
