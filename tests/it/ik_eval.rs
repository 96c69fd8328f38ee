//! Occlusion fill on the IK hold-out sets (tools/ik_data.py), through the real ONNX MLPs.

use posebridge::config::Config;
use posebridge::ik::eval::{evaluate, Dataset, Report};
use posebridge::runtime::{library, manifest::Manifest, session::Model, session::SessionOptions};

fn report(set: &str) -> Report {
    let config = Config::default();
    let (_, env) = library::init(None, config.global_pool()).expect("ONNX Runtime (make setup)");
    let dir = config.models_dir();
    let manifest = Manifest::load(&dir).unwrap();
    let load = |name| {
        Model::load(
            &env,
            &dir,
            &manifest,
            name,
            &["elbow"],
            &SessionOptions::default(),
        )
        .unwrap()
    };
    let (mut thesis, mut ours, mut seq) = (
        load("ik_mlp_thesis"),
        load("ik_mlp_posebridge"),
        load("ik_mlp_posebridge_seq"),
    );
    let path = format!(
        "{}/tests/fixtures/ik/{set}.json",
        env!("CARGO_MANIFEST_DIR")
    );
    let data: Dataset = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    evaluate(
        &data,
        0.5,
        &mut |x| thesis.run(x).unwrap().remove(0).data,
        &mut |x| ours.run(x).unwrap().remove(0).data,
        &mut |x| seq.run(x).unwrap().remove(0).data,
    )
    .0
}

#[test]
fn every_fill_beats_passing_the_occluded_detection_on() {
    for set in ["holdout_subject", "holdout_motion"] {
        let r = report(set);
        assert!(
            r.single_detected.frames > 1000,
            "{set}: enough occluded frames"
        );
        let raw = r.single_detected.mean_mm;
        for (name, s) in [
            ("geometric", &r.single_geometric_known_bones),
            ("thesis MLP", &r.single_mlp_thesis),
            (
                "posebridge MLP on circle",
                &r.single_mlp_on_circle_estimated_bones,
            ),
            (
                "sequence MLP on circle",
                &r.sequence_mlp_on_circle_calibrated_bones,
            ),
        ] {
            assert!(
                s.mean_mm < raw,
                "{set}: {name} {:.1} mm vs detected {raw:.1} mm",
                s.mean_mm
            );
        }
    }
}

#[test]
fn posebridge_mlp_beats_the_thesis_replica_on_both_hold_outs() {
    for set in ["holdout_subject", "holdout_motion"] {
        let r = report(set);
        let best = r
            .single_mlp_posebridge
            .mean_mm
            .min(r.single_mlp_on_circle_estimated_bones.mean_mm);
        assert!(
            best < r.single_mlp_thesis.mean_mm,
            "{set}: {best:.1} vs thesis {:.1}",
            r.single_mlp_thesis.mean_mm
        );
    }
}

#[test]
fn the_served_wrist_fill_beats_the_detection_and_the_blind_extensions_do_not() {
    for set in ["holdout_subject", "holdout_motion"] {
        let r = report(set);
        let raw = r.wrist_detected.mean_mm;
        assert!(
            r.wrist_detected.frames > 500,
            "{set}: enough occluded wrists"
        );
        assert!(
            r.wrist_single_project_detection.mean_mm < raw,
            "{set}: served fill"
        );
        // Why the service does not extend the upper arm: it is worse than nothing.
        assert!(r.wrist_single_extend_upper_arm.mean_mm > raw, "{set}");
    }
}

#[test]
fn the_stream_fill_meets_the_30_mm_target_on_both_hold_outs() {
    for set in ["holdout_subject", "holdout_motion"] {
        let r = report(set);
        let s = &r.sequence_mlp_seq;
        assert!(s.frames > 1000, "{set}: scored on the occluded frames");
        assert_eq!(s.frames, r.sequence_hold_last.frames, "{set}: same frames");
        assert!(s.mean_mm <= 30.0, "{set}: {:.1} mm", s.mean_mm);
        // History helps: better than the same frames filled one at a time.
        assert!(
            s.mean_mm < r.single_mlp_posebridge.mean_mm,
            "{set}: {:.1} vs single frame {:.1}",
            s.mean_mm,
            r.single_mlp_posebridge.mean_mm
        );
    }
}
