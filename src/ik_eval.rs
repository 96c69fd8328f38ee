//! `posebridge ik-eval`: every occlusion-fill method on each generator's hold-outs, the
//! served fills' reliability tables, and throughput (the tables in docs/ik.md).

use std::path::{Path, PathBuf};

use anyhow::Context;
use posebridge::config::Config;
use posebridge::ik::eval::{evaluate_with, reliability, Calibration, Dataset, Report};
use posebridge::ik::expected_error::{ErrorMap, OUT_OF_DISTRIBUTION_MARGIN};
use posebridge::ik::sides_eval::{flips_from_tags, repaired, Confusion, Mode};
use posebridge::runtime::session::{Model, SessionOptions};
use posebridge::runtime::{library, manifest::Manifest};

/// The hold-out sets of one generator: every `*.json` in `dir`, by name.
fn sets_in(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    if dir.is_file() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let mut sets: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            // `*.tags.json` are a generator's sidecars (what it did to each case), not sets.
            let name = p.file_name().unwrap_or_default().to_string_lossy();
            name.ends_with(".json") && !name.ends_with(".tags.json")
        })
        .collect();
    sets.sort();
    Ok(sets)
}

/// The three networks, loaded once.
struct Nets {
    thesis: Model,
    ours: Model,
    seq: Model,
}

impl Nets {
    /// Every method on `data`, the served fills' expected errors mapped by `errors`.
    fn evaluate(
        &mut self,
        data: &Dataset,
        threshold: f32,
        errors: &ErrorMap,
    ) -> (Report, Calibration) {
        let run =
            |m: &mut Model, x: &[f32]| m.run(x).map(|mut o| o.remove(0).data).unwrap_or_default();
        let (thesis, ours, seq) = (&mut self.thesis, &mut self.ours, &mut self.seq);
        evaluate_with(
            data,
            threshold,
            errors,
            &mut |x| run(thesis, x),
            &mut |x| run(ours, x),
            &mut |x| run(seq, x),
        )
    }

    /// The set with each served path's swap repair ([`MODES`]'s order): each path's
    /// evaluation, its (expected, observed) pairs in one [`Calibration`], and the repair's
    /// confusion against `flips`.
    fn served(
        &mut self,
        data: &Dataset,
        threshold: f32,
        errors: &ErrorMap,
        flips: Option<&[Vec<bool>]>,
    ) -> anyhow::Result<Served> {
        let (mut reports, mut pooled, mut confusion) =
            (Vec::new(), Calibration::default(), Vec::new());
        for mode in MODES {
            let (set, c) = repaired(data, threshold, mode, flips);
            confusion.push((mode, c));
            let (report, pairs) = self.evaluate(&set, threshold, errors);
            match mode {
                Mode::Single { bones: false } => pooled.single_default = pairs.single_default,
                Mode::Single { bones: true } => {
                    pooled.single_default_known_bones = pairs.single_default_known_bones
                }
                Mode::Stream => pooled.sequence_default = pairs.sequence_default,
            }
            reports.push(report);
        }
        let reports = <[_; 3]>::try_from(reports).map_err(|_| anyhow::anyhow!("three modes"))?;
        Ok(Served {
            reports,
            pooled,
            confusion,
        })
    }
}

/// One set's served paths, each on its own swap repair ([`Nets::served`]).
struct Served {
    /// Every method's scores, per path in [`MODES`]'s order.
    reports: [Report; 3],
    /// Each path's (expected, observed) pairs.
    pooled: Calibration,
    /// The repair's confusion, per path.
    confusion: Vec<(Mode, Confusion)>,
}

/// (expected, observed) metres of one served fill.
type Pairs<'a> = &'a [(f64, f64)];

/// What `posebridge ik-eval` prints.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Task {
    /// Every method's table and the reliability tables per generator, then throughput.
    Tables,
    /// Fit the served map's knots on one set and print them.
    Calibrate,
    /// Choose [`posebridge::ik::expected_error::OUT_OF_DISTRIBUTION_MARGIN`] on tuning sets.
    TuneMargin,
    /// Only the swap detector's confusion (no networks).
    SidesOnly,
}

/// Runs `task` on the directories (one generator each); `Calibrate` on the one set in
/// `calibrate`, which fits [`ErrorMap::SERVED`]'s knots there and prints them.
pub fn run(
    dirs: &[PathBuf],
    threshold: f32,
    calibrate: Option<&Path>,
    task: Task,
    config: &Config,
) -> anyhow::Result<()> {
    if task == Task::SidesOnly {
        for generator in dirs {
            println!("\n## {}: left/right swaps\n", generator.display());
            let mut rows = Vec::new();
            for path in sets_in(generator)? {
                let data = load_set(&path)?;
                let flips = load_flips(&path, &data)?;
                for mode in MODES {
                    let (_, c) = repaired(&data, threshold, mode, flips.as_deref());
                    rows.push((set_name(&path), mode, c));
                }
            }
            print_confusion(&rows);
        }
        return Ok(());
    }
    let (_, env) = library::init(config.runtime.ort_library.as_deref(), config.global_pool())?;
    let dir = config.models_dir();
    let manifest = Manifest::load(&dir)?;
    let options = SessionOptions::default();
    let load = |name| Model::load(&env, &dir, &manifest, name, &["elbow"], &options);
    let mut nets = Nets {
        thesis: load("ik_mlp_thesis")?,
        ours: load("ik_mlp_posebridge")?,
        seq: load("ik_mlp_posebridge_seq")?,
    };
    if let (Task::Calibrate, Some(path)) = (task, calibrate) {
        let data = load_set(path)?;
        let (_, raw) = nets.evaluate(&data, threshold, &ErrorMap::IDENTITY);
        println!("\n## {} (raw expected errors)\n", path.display());
        print_reliability(&raw, None);
        let given: Vec<(f64, f64)> = [&raw.single_default_known_bones, &raw.sequence_default]
            .into_iter()
            .flatten()
            .copied()
            .collect();
        for (name, pairs) in [
            ("SERVED_ESTIMATED_BONES", &raw.single_default),
            ("SERVED_GIVEN_BONES", &given),
        ] {
            let knots = ErrorMap::fit(pairs);
            let cells: Vec<String> = knots
                .iter()
                .map(|(x, y)| format!("({x:.4}, {y:.4})"))
                .collect();
            println!("\n// {} elbows", pairs.len());
            println!(
                "const {name}: [(f32, f32); {}] = [{}];",
                knots.len(),
                cells.join(", ")
            );
        }
        return Ok(());
    }
    if task == Task::TuneMargin {
        let mut generators = Vec::new();
        for generator in dirs {
            let mut pooled = Calibration::default();
            for path in sets_in(generator)? {
                // The generator's flips record only scores the repair, not the pairs.
                let served = nets.served(&load_set(&path)?, threshold, &ErrorMap::FITTED, None)?;
                pool(&mut pooled, served.pooled);
            }
            generators.push((generator.display().to_string(), pooled));
        }
        return tune_margin(&generators);
    }
    for generator in dirs {
        let sets = sets_in(generator)?;
        if sets.is_empty() {
            println!("\n{}: no hold-out sets\n", generator.display());
            continue;
        }
        let mut reports = Vec::new();
        let mut pooled = Calibration::default();
        let mut confusion = Vec::new();
        for path in &sets {
            let data = load_set(path)?;
            let flips = load_flips(path, &data)?;
            let (plain, _) = nets.evaluate(&data, threshold, &ErrorMap::SERVED);
            // The same set with the swap repair of each served path: single frames without
            // and with the true bones, and streams.
            let Served {
                reports: [single, known, stream],
                pooled: pairs,
                confusion: modes,
            } = nets.served(&data, threshold, &ErrorMap::SERVED, flips.as_deref())?;
            confusion.extend(modes.into_iter().map(|(m, c)| (set_name(path), m, c)));
            pool(&mut pooled, pairs);
            let rows = with_repair(
                serde_json::to_value(plain)?,
                &serde_json::to_value(single)?,
                &serde_json::to_value(known)?,
                &serde_json::to_value(stream)?,
            )?;
            reports.push((set_name(path), rows));
        }
        println!("\n## {}\n", generator.display());
        print_scores(&reports)?;
        print_reliability(&pooled, Some(config.ik.max_expected_error_m));
        println!("\nleft/right swaps (src/ik/sides.rs), frames");
        print_confusion(&confusion);
    }
    fixture_swaps(threshold)?;
    throughput(&mut nets.thesis, &mut nets.ours, &mut nets.seq);
    Ok(())
}

/// The three served fills' (expected, observed) pairs, by name.
fn served_fills(c: &Calibration) -> [(&'static str, Pairs<'_>); 3] {
    [
        ("single_default", &c.single_default),
        ("single_default_known_bones", &c.single_default_known_bones),
        ("sequence_default", &c.sequence_default),
    ]
}

fn pool(into: &mut Calibration, c: Calibration) {
    into.single_default.extend(c.single_default);
    into.single_default_known_bones
        .extend(c.single_default_known_bones);
    into.sequence_default.extend(c.sequence_default);
}

/// The worst decile's |observed / expected − 1| of `pairs` with the expected errors
/// times `margin`.
fn worst_decile(pairs: &[(f64, f64)], margin: f64) -> f64 {
    let scaled: Vec<(f64, f64)> = pairs.iter().map(|&(e, o)| (e * margin, o)).collect();
    reliability(&scaled)
        .iter()
        .map(|d| (d.observed_mm / d.expected_mm.max(1e-9) - 1.0).abs())
        .fold(0.0, f64::max)
}

/// The margin in 1.00…2.50 (steps of 0.01) whose worst decile over every generator and
/// served fill is smallest, with each fill's worst decile at 1 and at that margin.
fn tune_margin(generators: &[(String, Calibration)]) -> anyhow::Result<()> {
    let all: Vec<(&str, &str, Pairs)> = generators
        .iter()
        .flat_map(|(g, c)| served_fills(c).map(|(f, p)| (g.as_str(), f, p)))
        .filter(|(_, _, p)| p.len() >= 10)
        .collect();
    let worst = |m: f64| {
        all.iter()
            .map(|(_, _, p)| worst_decile(p, m))
            .fold(0.0, f64::max)
    };
    let best = (100..=250)
        .map(|i| f64::from(i) / 100.0)
        .min_by(|a, b| worst(*a).total_cmp(&worst(*b)))
        .context("no margin")?;
    println!("\nworst decile |observed / expected − 1| by margin on the expected error");
    println!("| set | fill | elbows | margin 1 | margin {best:.2} |");
    println!("|---|---|---|---|---|");
    for (g, f, p) in &all {
        println!(
            "| {g} | {f} | {} | {:.0} % | {:.0} % |",
            p.len(),
            worst_decile(p, 1.0) * 100.0,
            worst_decile(p, best) * 100.0
        );
    }
    println!(
        "\nbest margin {best:.2}: worst {:.0} % (1.00: {:.0} %)",
        worst(best) * 100.0,
        worst(1.0) * 100.0
    );
    Ok(())
}

/// The swap detector on MediaPipe's own world keypoints of the pose fixtures' photos
/// (tests/fixtures/pose/expected.json): none is swapped, so every repair is a false one.
fn fixture_swaps(threshold: f32) -> anyhow::Result<()> {
    use posebridge::ik::fill::{Frame, Observed};
    use posebridge::ik::{sides::detect, Point};
    use posebridge::pose::topology::{index_of, BODY_LANDMARKS};
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pose/expected.json");
    let expected: serde_json::Value = serde_json::from_slice(
        &std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?,
    )?;
    let (mut people, mut swaps, mut ambiguous) = (0, 0, 0);
    let fixtures = expected["fixtures"].as_object().context("fixtures")?;
    for person in fixtures
        .values()
        .filter_map(|f| f["people"].as_array())
        .flatten()
    {
        let mut frame: Frame = [None; BODY_LANDMARKS];
        let (world, image) = (&person["world_keypoints"], &person["keypoints"]);
        for (w, k) in world
            .as_array()
            .into_iter()
            .flatten()
            .zip(image.as_array().into_iter().flatten())
        {
            let coord = |c: &str| w[c].as_f64().unwrap_or(f64::NAN) as f32;
            if let Some(i) = w["name"].as_str().and_then(index_of) {
                frame[i] = Some(Observed {
                    position: Point::new(coord("x"), coord("y"), coord("z")),
                    visibility: k["visibility"].as_f64().unwrap_or(0.0) as f32,
                });
            }
        }
        let d = detect(&frame, threshold, [None; 2]);
        people += 1;
        swaps += usize::from(d.repair.any());
        ambiguous += usize::from(d.ambiguous);
    }
    println!(
        "\nleft/right swaps on MediaPipe's keypoints of the fixtures' photos ({}): {people} people, {swaps} swapped, {ambiguous} ambiguous",
        path.strip_prefix(env!("CARGO_MANIFEST_DIR")).unwrap_or(&path).display()
    );
    Ok(())
}

/// The repair of each served path, in the order the tables use.
const MODES: [Mode; 3] = [
    Mode::Single { bones: false },
    Mode::Single { bones: true },
    Mode::Stream,
];

fn set_name(path: &Path) -> String {
    path.file_stem()
        .unwrap_or_default()
        .to_string_lossy()
        .into_owned()
}

/// The generator's record of its flips (`NAME.tags.json` beside `NAME.json`), if any.
fn load_flips(path: &Path, data: &Dataset) -> anyhow::Result<Option<Vec<Vec<bool>>>> {
    let tags = path.with_extension("tags.json");
    if !tags.is_file() {
        return Ok(None);
    }
    let bytes = std::fs::read(&tags).with_context(|| format!("reading {}", tags.display()))?;
    flips_from_tags(&bytes, data)
        .map(Some)
        .with_context(|| format!("parsing {}", tags.display()))
}

/// The table's rows: the plain evaluation's, except that the served fills (`*_default`)
/// are the repaired ones (what the service serves), the plain ones kept as
/// `*_default_without_sides_repair`; and the baselines with the same repair as extra rows
/// `*_sides_repaired`.
fn with_repair(
    plain: serde_json::Value,
    single: &serde_json::Value,
    known: &serde_json::Value,
    stream: &serde_json::Value,
) -> anyhow::Result<serde_json::Value> {
    let mut rows = plain.as_object().context("report")?.clone();
    let served = [
        ("single_default", single),
        ("single_default_known_bones", known),
        ("sequence_default", stream),
    ];
    for (key, from) in served {
        if let Some(v) = rows.insert(key.into(), from[key].clone()) {
            rows.insert(format!("{key}_without_sides_repair"), v);
        }
    }
    let baselines = [
        ("single_midpoint", single),
        ("single_geometric_estimated_bones", single),
        ("single_geometric_known_bones", known),
        ("single_mlp_posebridge", single),
        ("single_mlp_posebridge_known_bones", known),
        ("sequence_geometric_estimated_bones", stream),
        ("sequence_geometric_known_bones", stream),
        ("sequence_mlp_seq", stream),
    ];
    for (key, from) in baselines {
        rows.insert(format!("{key}_sides_repaired"), from[key].clone());
    }
    Ok(serde_json::Value::Object(rows))
}

fn nats(v: Option<f32>) -> String {
    v.map_or("–".into(), |v| format!("{v:.1}"))
}

/// The swap detector's confusion per set and served path.
fn print_confusion(rows: &[(String, Mode, Confusion)]) {
    println!("| set | repair | frames | flipped | caught (exactly) | missed | false swaps | ambiguous, left alone: flipped / not | evidence (nats): weakest flipped / strongest not |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for (set, mode, c) in rows {
        let mode = match mode {
            Mode::Single { bones: false } => "single frame",
            Mode::Single { bones: true } => "single frame, true bones",
            Mode::Stream => "stream",
        };
        println!(
            "| {set} | {mode} | {} | {} | {} ({}) | {} | {} | {} / {} | {} / {} |",
            c.frames,
            c.flipped,
            c.caught,
            c.caught_exactly,
            c.flipped - c.caught,
            c.false_swaps,
            c.ambiguous_flipped,
            c.ambiguous_unflipped,
            nats(c.flipped_min_nats),
            nats(c.unflipped_max_nats)
        );
    }
}

fn load_set(path: &Path) -> anyhow::Result<Dataset> {
    serde_json::from_slice(
        &std::fs::read(path).with_context(|| format!("reading {}", path.display()))?,
    )
    .with_context(|| format!("parsing {}", path.display()))
}

fn print_scores(reports: &[(String, serde_json::Value)]) -> anyhow::Result<()> {
    println!(
        "| method | {} |",
        reports
            .iter()
            .map(|(n, _)| format!("{n} mean / p95 mm (frames)"))
            .collect::<Vec<_>>()
            .join(" | ")
    );
    println!("|---|{}", "---|".repeat(reports.len()));
    let first = reports[0].1.as_object().context("report")?.clone();
    for key in first.keys() {
        let cells: Vec<String> = reports
            .iter()
            .map(|(_, r)| {
                let s = &r[key];
                format!(
                    "{:.1} / {:.1} ({})",
                    s["mean_mm"].as_f64().unwrap_or(0.0),
                    s["p95_mm"].as_f64().unwrap_or(0.0),
                    s["frames"]
                )
            })
            .collect();
        println!("| {key} | {} |", cells.join(" | "));
    }
    Ok(())
}

/// Expected against observed error by decile of `expected_error_m`, all sets pooled;
/// with the governor's bound, what it holds and what it drives.
fn print_reliability(c: &Calibration, bound_m: Option<f32>) {
    let fills = served_fills(c);
    let tables: Vec<_> = fills.iter().map(|(_, p)| reliability(p)).collect();
    println!("\nreliability: expected / observed elbow error (mm) by decile of expected_error_m");
    println!("| decile | {} |", fills.map(|(n, _)| n).join(" | "));
    println!("|---|{}", "---|".repeat(fills.len()));
    for k in 0..10 {
        let cells: Vec<String> = tables
            .iter()
            .map(|t| {
                t.get(k).map_or("–".into(), |d| {
                    format!("{:.0} / {:.0}", d.expected_mm, d.observed_mm)
                })
            })
            .collect();
        println!("| {} | {} |", k + 1, cells.join(" | "));
    }
    let worst: Vec<String> = fills
        .iter()
        .map(|(_, p)| format!("{:.0} %", worst_decile(p, 1.0) * 100.0))
        .collect();
    println!(
        "| worst \\|observed / expected − 1\\| | {} |",
        worst.join(" | ")
    );
    if let Some(bound) = bound_m.map(f64::from) {
        // Held: the governor's `uncertain_fill` (expected_error_m above the bound).
        let cells: Vec<String> = fills
            .iter()
            .map(|(_, p)| {
                let (held, driven): (Vec<_>, Vec<_>) = p.iter().partition(|(e, _)| *e > bound);
                let mean = |v: &[&(f64, f64)]| {
                    v.iter().map(|(_, o)| o).sum::<f64>() / v.len().max(1) as f64 * 1e3
                };
                let margin = f64::from(OUT_OF_DISTRIBUTION_MARGIN);
                let before = p.iter().filter(|(e, _)| *e > bound * margin).count();
                let share = |n: usize| n as f64 * 100.0 / p.len().max(1) as f64;
                format!(
                    "{:.0} % ({:.0} / {:.0} mm); without the margin {:.0} %",
                    share(held.len()),
                    mean(&held),
                    mean(&driven),
                    share(before)
                )
            })
            .collect();
        println!(
            "| held (expected > {:.0} mm): share (observed held / driven) | {} |",
            bound * 1e3,
            cells.join(" | ")
        );
    }
}

/// Frames per second of each fill method, in process, on one thread, side by side.
fn throughput(thesis: &mut Model, ours: &mut Model, seq: &mut Model) {
    use posebridge::ik::{bones::ArmBones, geometric::solve_elbow, Point};
    use std::time::Instant;
    let bones = ArmBones {
        upper_arm: 0.31,
        forearm: 0.26,
    };
    let n = 1_000_000;
    let started = Instant::now();
    let mut sink = 0.0f32;
    for i in 0..n {
        let t = i as f32 * 1e-6;
        let w = Point::new(0.3 + t * 0.1, -0.2 + t * 0.05, -0.1);
        if let Some(sol) = solve_elbow(
            &Point::new(0.2, -0.5, 0.0),
            &w,
            &bones,
            &Point::new(0.35, -0.3, t),
        ) {
            sink += sol.elbow.x;
        }
    }
    let geometric = n as f64 / started.elapsed().as_secs_f64();
    let batch = 4096;
    let mut rate = |m: &mut Model, width: usize| {
        let input: Vec<f32> = (0..batch * width)
            .map(|i| (i % 97) as f32 * 0.003)
            .collect();
        let _ = m.run(&input);
        let started = Instant::now();
        let rounds = 50;
        for _ in 0..rounds {
            if let Ok(out) = m.run(&input) {
                sink += out[0].data[0];
            }
        }
        (rounds * batch) as f64 / started.elapsed().as_secs_f64()
    };
    let (t, o, q) = (
        rate(thesis, 6),
        rate(ours, posebridge::ik::mlp::POSEBRIDGE_INPUTS),
        rate(seq, posebridge::ik::mlp::SEQUENCE_INPUTS),
    );
    println!("\nthroughput, one thread (frames/s; MLPs batched {batch} rows a run)");
    println!("| method | frames/s |");
    println!("|---|---|");
    println!("| geometric two-bone IK | {geometric:.0} |");
    println!("| thesis replica MLP | {t:.0} |");
    println!("| posebridge MLP | {o:.0} |");
    println!("| posebridge sequence MLP | {q:.0} |");
    std::hint::black_box(sink);
}
