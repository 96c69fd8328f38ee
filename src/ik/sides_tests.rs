//! The swap detector's unit tests (a file of their own to keep `sides.rs` short).

use super::*;
use crate::ik::fill::Observed;
use crate::pose::topology::BODY_LANDMARKS;

fn pt(x: f32, y: f32, z: f32) -> Point {
    Point::new(x, y, z)
}

/// A person facing the camera (shoulders 0.38 m apart) with the given elbows and wrists,
/// left then right; every joint confident.
fn person(elbows: [Point; 2], wrists: [Point; 2]) -> Frame {
    let mut f: Frame = [None; BODY_LANDMARKS];
    let mut put = |i: usize, p: Point| {
        f[i] = Some(Observed {
            position: p,
            visibility: 0.95,
        })
    };
    put(11, pt(0.19, -0.5, 0.0));
    put(12, pt(-0.19, -0.5, 0.0));
    put(23, pt(0.1, 0.0, 0.0));
    put(24, pt(-0.1, 0.0, 0.0));
    put(13, elbows[0]);
    put(14, elbows[1]);
    put(15, wrists[0]);
    put(16, wrists[1]);
    f
}

/// Arms hanging, elbows bent forward.
fn hanging() -> Frame {
    person(
        [pt(0.21, -0.19, 0.0), pt(-0.21, -0.19, 0.0)],
        [pt(0.21, -0.09, -0.23), pt(-0.21, -0.09, -0.23)],
    )
}

fn occlude(mut f: Frame, i: usize, by: Point) -> Frame {
    if let Some(o) = f[i].as_mut() {
        o.position += by;
        o.visibility = 0.1;
    }
    f
}

const NONE: Repair = Repair {
    shoulders: false,
    arms: false,
    body: false,
};

#[test]
fn a_frame_as_labelled_is_left_alone() {
    let d = detect(&hanging(), 0.5, [None; 2]);
    assert_eq!(d.repair, NONE);
    assert!(d.evidence_nats < 0.0 && !d.ambiguous, "{d:?}");
}

#[test]
fn every_kind_of_swap_is_repaired_exactly() {
    for swap in &Repair::ALL[1..] {
        let swapped = swap.apply(&hanging());
        let d = detect(&swapped, 0.5, [None; 2]);
        assert_eq!(d.repair, *swap, "{swap:?}: {d:?}");
        assert_eq!(d.repair.apply(&swapped), hanging());
    }
}

#[test]
fn a_swapped_frame_with_an_occluded_elbow_and_given_bones_is_repaired() {
    let f = occlude(hanging(), 13, pt(0.05, 0.08, -0.1));
    let arms = Repair {
        shoulders: false,
        arms: true,
        body: false,
    };
    let bones = Some(ArmBones {
        upper_arm: 0.31,
        forearm: 0.25,
    });
    let d = detect(&arms.apply(&f), 0.5, [bones; 2]);
    assert_eq!(d.repair, arms, "{d:?}");
    // The same frame as labelled is not touched.
    assert_eq!(detect(&f, 0.5, [bones; 2]).repair, NONE);
}

#[test]
fn crossed_arms_and_hands_together_are_not_swapped() {
    // Forearms crossed in front of the chest, each wrist by the other shoulder.
    let crossed = person(
        [pt(0.2, -0.25, -0.18), pt(-0.2, -0.25, -0.18)],
        [pt(-0.05, -0.3, -0.28), pt(0.05, -0.32, -0.3)],
    );
    // Hands together in front.
    let together = person(
        [pt(0.22, -0.22, -0.15), pt(-0.22, -0.22, -0.15)],
        [pt(0.02, -0.12, -0.33), pt(-0.02, -0.12, -0.33)],
    );
    for (name, f) in [("crossed", crossed), ("together", together)] {
        let d = detect(&f, 0.5, [None; 2]);
        assert_eq!(d.repair, NONE, "{name}: {d:?}");
    }
}

#[test]
fn elbows_by_the_midline_are_ambiguous_and_left_alone() {
    // Arms folded high: both elbows in front of the sternum, about as far from either
    // shoulder, both wrists up by the face. Nothing in one frame says which arm is which.
    let folded = person(
        [pt(0.03, -0.33, -0.26), pt(-0.03, -0.31, -0.27)],
        [pt(0.05, -0.58, -0.3), pt(-0.05, -0.57, -0.31)],
    );
    let arms = Repair {
        shoulders: false,
        arms: true,
        body: false,
    };
    for f in [folded, arms.apply(&folded)] {
        let d = detect(&f, 0.5, [None; 2]);
        assert_eq!(d.repair, NONE, "{d:?}");
        assert!(d.evidence_nats.abs() < MARGIN_NATS, "{d:?}");
    }
}

#[test]
fn a_stream_sees_a_sudden_exchange_that_one_frame_cannot() {
    // The folded pose, moving a little, whose arm labels exchange for three frames.
    let folded = |t: f32| {
        person(
            [
                pt(0.03 + 0.01 * t, -0.33, -0.26),
                pt(-0.03 + 0.01 * t, -0.31, -0.27),
            ],
            [
                pt(0.05 + 0.01 * t, -0.58, -0.3),
                pt(-0.05 + 0.01 * t, -0.57, -0.31),
            ],
        )
    };
    // Far enough apart that the exchange is a jump: elbows 8 cm, wrists 12 cm.
    let folded = |t: f32| {
        let mut f = folded(t);
        for (i, dx) in [(13, 0.05), (14, -0.05), (15, 0.06), (16, -0.06)] {
            if let Some(o) = f[i].as_mut() {
                o.position.x += dx;
            }
        }
        f
    };
    let arms = Repair {
        shoulders: false,
        arms: true,
        body: false,
    };
    let mut tracker = SideTracker::default();
    for k in 0..12 {
        let t = k as f32 / 30.0;
        let flipped = (5..8).contains(&k);
        let f = if flipped {
            arms.apply(&folded(t))
        } else {
            folded(t)
        };
        let d = tracker.observe(&f, 0.5, [None; 2], f64::from(t));
        assert_eq!(d.repair.arms, flipped, "frame {k}: {d:?}");
        // One frame alone does not repair it.
        assert_eq!(detect(&f, 0.5, [None; 2]).repair, NONE, "frame {k}");
    }
}

#[test]
fn a_repair_names_the_labels_it_moved() {
    let r = Repair {
        shoulders: true,
        arms: false,
        body: false,
    };
    assert!(r.moved(11) && r.moved(12) && !r.moved(13) && !r.moved(23));
    let a = Repair {
        shoulders: false,
        arms: true,
        body: false,
    };
    assert!(!a.moved(11) && a.moved(14) && a.moved(16) && a.moved(21) && !a.moved(24));
}

#[test]
fn a_whole_body_mirror_in_a_stream_is_repaired_whole_and_one_frame_cannot_tell() {
    let mirror = |mut f: Frame| {
        for (l, r) in [(11, 12), (13, 14), (15, 16), (23, 24)] {
            f.swap(l, r);
        }
        f
    };
    // The detector mirrors every label, hips too, for 10 frames (a third of a second).
    let mut tracker = SideTracker::default();
    for k in 0..25 {
        let t = k as f32 / 30.0;
        let mirrored = (5..15).contains(&k);
        let f = if mirrored {
            mirror(hanging())
        } else {
            hanging()
        };
        let d = tracker.observe(&f, 0.5, [None; 2], f64::from(t));
        let expected = if mirrored { Repair::MIRROR } else { NONE };
        assert_eq!(d.repair, expected, "frame {k}: {d:?}");
        assert_eq!(d.repair.as_str(), mirrored.then_some("mirror"));
        // Alone, a mirrored body reads as a person facing the other way.
        assert_eq!(detect(&f, 0.5, [None; 2]).repair, NONE, "frame {k}");
    }
    // A stream that starts mirrored has nothing to weigh it against.
    let mut fresh = SideTracker::default();
    assert_eq!(
        fresh
            .observe(&mirror(hanging()), 0.5, [None; 2], 0.0)
            .repair,
        NONE
    );
    assert!(Repair::MIRROR.moved(23) && Repair::MIRROR.moved(8) && !Repair::MIRROR.moved(0));
}
