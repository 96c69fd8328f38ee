//! Metric label lists that mirror an enum in a layer above `metrics`.

/// The event labels are the session events' kinds, every one (the teleop layer sits
/// above metrics, so the list is checked here rather than imported).
#[test]
fn teleop_event_labels_are_the_session_event_kinds() {
    use posebridge::teleop::types::SessionEvent as E;
    let every = [
        E::TrackingLost,
        E::TrackingFound,
        E::Watchdog,
        E::EStop {
            reason: String::new(),
        },
        E::Resumed,
        E::Shutdown,
        E::InputRejected {
            message: String::new(),
        },
        E::TakenOver { by: String::new() },
        E::TrackingError {
            detail: String::new(),
        },
        E::IdleTimeout,
        E::Engaged,
        E::OperatorAttached {
            operator: String::new(),
        },
        E::OperatorDetached {
            operator: String::new(),
            reason: String::new(),
        },
    ];
    // A new variant fails to compile here until it is listed.
    for e in &every {
        match e {
            E::TrackingLost
            | E::TrackingFound
            | E::Watchdog
            | E::EStop { .. }
            | E::Resumed
            | E::Shutdown
            | E::InputRejected { .. }
            | E::TakenOver { .. }
            | E::TrackingError { .. }
            | E::IdleTimeout
            | E::Engaged
            | E::OperatorAttached { .. }
            | E::OperatorDetached { .. } => {}
        }
    }
    let kinds: Vec<&str> = every.iter().map(E::kind).collect();
    assert_eq!(kinds, posebridge::metrics::TELEOP_EVENTS);
}
