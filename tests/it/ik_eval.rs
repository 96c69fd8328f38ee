//! Occlusion fill on the IK hold-out sets of both generators (tools/ik_data.py, trained on;
//! tools/ik_gen2.py, never trained on), through the real ONNX MLPs. The bounds are the
//! figures in docs/ik.md plus a little slack, so a regression fails them.

use posebridge::config::Config;
use posebridge::ik::eval::{evaluate, reliability, Calibration, Dataset, Report};
use posebridge::runtime::{library, manifest::Manifest, session::Model, session::SessionOptions};

fn report(set: &str) -> Report {
    evaluation("ik", set).0
}

/// One hold-out set of one generator: `ik` (tools/ik_data.py, which the networks train on)
/// or `ik2` (tools/ik_gen2.py, never trained on).
fn evaluation(generator: &str, set: &str) -> (Report, Calibration) {
    let path = format!(
        "{}/tests/fixtures/{generator}/{set}.json",
        env!("CARGO_MANIFEST_DIR")
    );
    let data: Dataset = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    evaluation_of(&data)
}

/// Every method on `data`, through the real networks.
fn evaluation_of(data: &Dataset) -> (Report, Calibration) {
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
    evaluate(
        data,
        0.5,
        &mut |x| thesis.run(x).unwrap().remove(0).data,
        &mut |x| ours.run(x).unwrap().remove(0).data,
        &mut |x| seq.run(x).unwrap().remove(0).data,
    )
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
fn streams_keep_their_history_advantage_on_both_hold_outs() {
    for set in ["holdout_subject", "holdout_motion"] {
        let r = report(set);
        let s = &r.sequence_default;
        assert!(s.frames > 1000, "{set}: scored on the occluded frames");
        assert_eq!(s.frames, r.sequence_hold_last.frames, "{set}: same frames");
        // Issue 4's 30 mm (docs/ik.md): met on the subject hold-out, not on the motion one.
        assert!(s.mean_mm <= 37.5, "{set}: {:.1} mm", s.mean_mm);
        // History helps: better than the same frames filled one at a time.
        assert!(
            s.mean_mm < r.single_default.mean_mm,
            "{set}: {:.1} vs single frame {:.1}",
            s.mean_mm,
            r.single_default.mean_mm
        );
        assert!(
            r.sequence_mlp_seq.mean_mm < r.single_mlp_posebridge.mean_mm,
            "{set}"
        );
    }
}

/// Out of distribution, on the generator the networks never saw (tools/ik_gen2.py): the
/// default fill is never much worse than the better of the network alone and the
/// geometry, the request's bones count, and streams keep their history advantage. Issue
/// 17's 0.8 × targets are not met (docs/ik.md, second round: 152.2 / 106.4 mm without
/// bones, 145.9 / 98.3 with them, 90.6 mm in streams); the bounds hold today's figures.
#[test]
fn out_of_distribution_the_default_fill_yields_to_the_geometry_and_uses_the_bones() {
    for (set, without, with) in [
        ("holdout_single", 155.5, 149.0),
        ("holdout_seq", 109.5, 101.5),
    ] {
        let (r, _) = evaluation("ik2", set);
        assert!(
            r.single_default.frames >= 300,
            "{set}: {:?}",
            r.single_default
        );
        let d = r.single_default.mean_mm;
        let better = r
            .single_mlp_posebridge
            .mean_mm
            .min(r.single_geometric_estimated_bones.mean_mm);
        assert!(
            d <= 1.03 * better,
            "{set}: {d:.1} vs the better of the network alone and the geometry {better:.1}"
        );
        assert!(
            d < r.single_midpoint.mean_mm,
            "{set}: {d:.1} vs the midpoint"
        );
        assert!(
            r.single_default_known_bones.mean_mm < d,
            "{set}: the bones change the answer for the better"
        );
        assert!(d <= without, "{set}: {:?}", r.single_default);
        let known = &r.single_default_known_bones;
        assert!(known.mean_mm <= with, "{set}: {known:?}");
    }
    let (r, _) = evaluation("ik2", "holdout_seq");
    let stream = r.sequence_default.mean_mm;
    assert!(stream <= 94.0, "{:?}", r.sequence_default);
    assert!(stream < r.single_default.mean_mm, "history helps here too");
    assert!(stream < r.sequence_geometric_estimated_bones.mean_mm);
    assert!(stream <= 1.02 * r.sequence_mlp_seq.mean_mm);
}

#[test]
fn in_distribution_the_served_fills_stay_within_their_measured_errors() {
    // docs/ik.md, second round: 32.8 / 43.8 mm single frame, 32.0 / 33.4 mm in streams
    // (subject / motion); before the swivel augmentation 31.9 / 41.1 and 30.9 / 36.2.
    for (set, single, stream) in [
        ("holdout_subject", 34.0, 33.5),
        ("holdout_motion", 45.0, 35.0),
    ] {
        let r = report(set);
        assert!(
            r.single_default.mean_mm <= single,
            "{set}: {:?}",
            r.single_default
        );
        assert!(
            r.sequence_default.mean_mm <= stream,
            "{set}: {:?}",
            r.sequence_default
        );
        assert!(r.single_default.mean_mm < r.single_geometric_estimated_bones.mean_mm);
    }
}

/// The served fills' (expected, observed) pairs of a generator's sets, each fill on the
/// set with its own path's swap repair, as `posebridge ik-eval` pools them.
fn pooled(generator: &str, sets: [&str; 2]) -> Calibration {
    use posebridge::ik::sides_eval::Mode;
    let mut pooled = Calibration::default();
    for set in sets {
        let (_, c) = evaluation_of(&repaired_set(generator, set, Mode::Single { bones: false }).0);
        pooled.single_default.extend(c.single_default);
        let (_, c) = evaluation_of(&repaired_set(generator, set, Mode::Single { bones: true }).0);
        pooled
            .single_default_known_bones
            .extend(c.single_default_known_bones);
        let (_, c) = evaluation_of(&repaired_set(generator, set, Mode::Stream).0);
        pooled.sequence_default.extend(c.sequence_default);
    }
    pooled
}

/// The worst decile's |observed / expected − 1|.
fn worst_decile(pairs: &[(f64, f64)]) -> f64 {
    reliability(pairs)
        .iter()
        .map(|d| (d.observed_mm / d.expected_mm - 1.0).abs())
        .fold(0.0, f64::max)
}

/// Issue 17 asks every decile within ±30 % of its mean `expected_error_m` on both
/// generators; that is met only for the single frame with bones on `ik2` (25 %,
/// docs/ik.md). The second generator's elbows are about twice as far off as the first's
/// at every value of every one-frame feature, so the served map is the first generator's
/// fit times a margin chosen on tuning data (`OUT_OF_DISTRIBUTION_MARGIN`). What holds on
/// the hold-outs: every decile within ±55 % on both (50 / 53 / 48 % and 43 / 25 / 37 %);
/// the margin more than halves the worst decile over both generators; and out of
/// distribution the estimate still ranks.
#[test]
fn expected_error_is_within_55_percent_on_both_generators_and_ranks_out_of_distribution() {
    use posebridge::ik::expected_error::OUT_OF_DISTRIBUTION_MARGIN;
    let c = pooled("ik", ["holdout_subject", "holdout_motion"]);
    let ood = pooled("ik2", ["holdout_single", "holdout_seq"]);
    let without_margin = |pairs: &[(f64, f64)]| -> Vec<(f64, f64)> {
        let m = f64::from(OUT_OF_DISTRIBUTION_MARGIN);
        pairs.iter().map(|&(e, o)| (e / m, o)).collect()
    };
    let (mut worst, mut worst_unscaled) = (0.0f64, 0.0f64);
    for (fill, pairs, other) in [
        ("single", &c.single_default, &ood.single_default),
        (
            "with bones",
            &c.single_default_known_bones,
            &ood.single_default_known_bones,
        ),
        ("stream", &c.sequence_default, &ood.sequence_default),
    ] {
        for (generator, p) in [("ik", pairs), ("ik2", other)] {
            let deciles = reliability(p);
            assert_eq!(deciles.len(), 10, "{generator} {fill}");
            for (k, d) in deciles.iter().enumerate() {
                let ratio = d.observed_mm / d.expected_mm;
                assert!(
                    (0.45..=1.55).contains(&ratio),
                    "{generator} {fill} decile {}: expected {:.0} mm, observed {:.0} mm",
                    k + 1,
                    d.expected_mm,
                    d.observed_mm
                );
            }
            worst = worst.max(worst_decile(p));
            worst_unscaled = worst_unscaled.max(worst_decile(&without_margin(p)));
        }
        let o = reliability(other);
        let mean = |d: &[posebridge::ik::eval::Decile]| {
            d.iter().map(|d| d.observed_mm).sum::<f64>() / d.len() as f64
        };
        let (top, bottom) = (mean(&o[8..]), mean(&o[..5]));
        assert!(
            top > 1.2 * bottom,
            "{fill}: {top:.0} vs {bottom:.0} mm: {o:?}"
        );
    }
    // The one fill that meets issue 17's ±30 % out of distribution.
    let with_bones = worst_decile(&ood.single_default_known_bones);
    assert!(with_bones <= 0.30, "ik2 with bones: {with_bones:.2}");
    assert!(
        worst < 0.5 * worst_unscaled,
        "worst decile {worst:.2} with the margin, {worst_unscaled:.2} without"
    );
}

/// A generator's set with the swap repair of one served path, and its confusion.
fn repaired_set(
    generator: &str,
    set: &str,
    mode: posebridge::ik::sides_eval::Mode,
) -> (Dataset, posebridge::ik::sides_eval::Confusion) {
    let dir = format!("{}/tests/fixtures/{generator}", env!("CARGO_MANIFEST_DIR"));
    let data: Dataset =
        serde_json::from_slice(&std::fs::read(format!("{dir}/{set}.json")).unwrap()).unwrap();
    let flips = std::fs::read(format!("{dir}/{set}.tags.json"))
        .ok()
        .map(|t| posebridge::ik::sides_eval::flips_from_tags(&t, &data).unwrap());
    posebridge::ik::sides_eval::repaired(&data, 0.5, mode, flips.as_deref())
}

#[test]
fn the_swap_detector_catches_the_second_generators_flips_and_swaps_almost_nothing_else() {
    use posebridge::ik::sides_eval::Mode;
    let modes = [
        Mode::Single { bones: false },
        Mode::Single { bones: true },
        Mode::Stream,
    ];
    for set in ["holdout_single", "holdout_seq"] {
        for mode in modes {
            let (_, c) = repaired_set("ik2", set, mode);
            assert!(c.flipped >= 30, "{set}: the generator's flips are read");
            assert!(c.caught * 100 >= c.flipped * 95, "{set} {mode:?}: {c:?}");
            assert!(c.false_swaps <= 1, "{set} {mode:?}: {c:?}");
        }
    }
    // tools/ik_data.py never flips: every swap is a false one (docs/ik.md: 1 in 10 800
    // single frames without bones, none with bones or in streams).
    for set in ["holdout_subject", "holdout_motion"] {
        for mode in modes {
            let (_, c) = repaired_set("ik", set, mode);
            assert_eq!(c.flipped, 0);
            assert!(c.false_swaps <= 2, "{set} {mode:?}: {c:?}");
        }
    }
}

#[test]
fn with_the_swap_repair_the_served_fill_meets_the_issues_ratio_out_of_distribution() {
    use posebridge::ik::sides_eval::Mode;
    // The issue's baselines are the plain ones (docs/ik.md gives the ratio against the
    // repaired baselines too).
    let (plain, _) = evaluation("ik2", "holdout_single");
    let (single, _) =
        evaluation_of(&repaired_set("ik2", "holdout_single", Mode::Single { bones: false }).0);
    let (known, _) =
        evaluation_of(&repaired_set("ik2", "holdout_single", Mode::Single { bones: true }).0);
    let best = plain
        .single_midpoint
        .mean_mm
        .min(plain.single_geometric_estimated_bones.mean_mm);
    let d = single.single_default.mean_mm;
    assert!(d <= 0.8 * best, "{d:.1} mm vs {best:.1} mm");
    let k = known.single_default_known_bones.mean_mm;
    let g = plain.single_geometric_known_bones.mean_mm;
    assert!(k <= 0.8 * g, "{k:.1} mm vs {g:.1} mm");
    // The repair is most of the gain: the fill stays level with the repaired geometry.
    let repaired_best = single
        .single_midpoint
        .mean_mm
        .min(single.single_geometric_estimated_bones.mean_mm);
    assert!(
        d <= 1.03 * repaired_best,
        "{d:.1} mm vs {repaired_best:.1} mm"
    );
    assert!(d < plain.single_default.mean_mm - 30.0, "the repair gains");
}
