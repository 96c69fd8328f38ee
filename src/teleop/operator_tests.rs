use super::*;

fn desk(allow_takeover: bool) -> (Arc<Desk>, Arc<Metrics>) {
    let metrics = Arc::new(Metrics::new(&[]));
    let d = Desk::new(
        "arm-1",
        Arc::default(),
        allow_takeover,
        Some(metrics.clone()),
    );
    (Arc::new(d), metrics)
}

fn req(client_id: &str, take_over: bool) -> AttachRequest<'_> {
    AttachRequest {
        client_id,
        take_over,
    }
}

fn input() -> SessionInput {
    SessionInput::Keypoints {
        keypoints: Vec::new(),
        capture_us: 7,
    }
}

#[tokio::test]
async fn inputs_need_a_controller_and_its_end_is_told_at_once() {
    let (d, _) = desk(false);
    let mut a = d.attach(&req("station", false)).unwrap();
    assert!(matches!(
        a.outputs.try_recv(),
        Ok(OperatorOutput::Controller(ControllerState {
            connected: false,
            ..
        }))
    ));
    let port = a.port();
    assert_eq!(
        port.submit(input()),
        Err(Refusal::NoController {
            robot_id: "arm-1".into()
        })
    );
    let c = d.connect("robot-pc", "so101", vec!["j1".into()]);
    let tag = port.submit(input()).unwrap();
    assert_eq!(d.take_input().map(|((_, t), _)| t), Some(tag));
    assert_eq!(port.controller().robot.as_deref(), Some("so101"));
    port.resume().unwrap();
    drop(c);
    assert!(matches!(
        a.outputs.try_recv(),
        Ok(OperatorOutput::ControllerLeft)
    ));
    assert!(matches!(
        a.outputs.try_recv(),
        Ok(OperatorOutput::Controller(ControllerState {
            connected: false,
            ..
        }))
    ));
    assert!(port.submit(input()).is_err());
    assert!(
        port.resume().is_err(),
        "nothing to resume with no controller"
    );
}

#[tokio::test]
async fn refusals_takeovers_and_detaches_are_counted() {
    let (d, m) = desk(false);
    let a = d.attach(&req("a", false)).unwrap();
    let e = d.attach(&req("b", true)).err().unwrap();
    assert!(e.to_string().contains("does not allow"), "{e}");
    assert_eq!(e.kind(), "already_attached");
    drop(a);
    let b = d.attach(&req("b", false)).unwrap();
    assert_eq!(d.operator().unwrap().client_id, "b");
    drop(b);
    assert!(d.operator().is_none());
    let count = |v: &prometheus::IntCounterVec, l: &str| v.with_label_values(&[l]).get();
    assert_eq!(count(&m.operator_attach, "attached"), 2);
    assert_eq!(count(&m.operator_attach, "refused"), 1);
    assert_eq!(count(&m.operator_detach, "left"), 2);
}

#[tokio::test]
async fn an_operators_stop_latches_with_no_controller_too() {
    let (d, _) = desk(true);
    let a = d.attach(&req("a", false)).unwrap();
    assert!(a.port().estop("button", Some("key-1")));
    let s = a.port().latch().get().unwrap();
    assert_eq!(
        (s.reason.as_str(), s.by.as_deref()),
        ("button", Some("key-1"))
    );
    let b = d.attach(&req("b", true)).unwrap();
    assert!(a.displaced.is_cancelled());
    assert!(!a.port().estop("again", None), "already latched");
    drop(a);
    assert_eq!(d.operator().unwrap().operator_id, b.info.operator_id);
}
