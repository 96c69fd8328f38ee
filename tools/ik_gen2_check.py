"""`tools/ik_gen2.py --self-check`: verifies what the generator's docstring states.

Checks run on the written hold-out files (`--out DIR`, or a fresh temporary copy) and on a
larger in-memory draw for the tag proportions. Each check prints one line; any FAIL makes the
command exit 1.
"""

import json
import os
import tempfile

import numpy as np

N_PROP_SINGLE = 4000
N_PROP_SEQ = 400


class Report:
    def __init__(self):
        self.ok = True

    def check(self, cond, msg):
        print(("ok   " if cond else "FAIL ") + msg)
        self.ok &= bool(cond)


def prop(rep, name, k, n, p):
    """Binomial proportion within 4 SD of the stated p."""
    sd = np.sqrt(p * (1 - p) / n)
    rep.check(abs(k / n - p) <= 4 * sd + 1e-12,
              f"{name}: {k}/{n} = {k / n:.3f}, stated {p:.3f} (±{4 * sd:.3f})")


def elbow_angle(X, s, e, w):
    u, f = X[:, e] - X[:, s], X[:, w] - X[:, e]
    c = np.einsum("ti,ti->t", u, f) / np.linalg.norm(u, axis=1) / np.linalg.norm(f, axis=1)
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def coverage(rep, name, vals, lo, hi, bins=10):
    h, _ = np.histogram(vals, bins=bins, range=(lo, hi))
    rep.check(h.min() > 0 and vals.min() >= lo - 0.5 and vals.max() <= hi + 0.5,
              f"{name} covers {lo:g}…{hi:g}: min {vals.min():.1f} max {vals.max():.1f}, "
              f"{bins} bins, fewest {h.min()} / most {h.max()}")


def check_file(rep, g, path, n, single):
    d = json.load(open(path))
    tags = json.load(open(path.replace(".json", ".tags.json")))["sequences"]
    size = os.path.getsize(path) / 1e6
    rep.check(d["joints"] == g.JOINTS and d["fps"] == 30 and len(d["sequences"]) == n
              and len(tags) == n and size <= 3.0,
              f"{os.path.basename(path)}: fixture format, {n} sequences, {size:.2f} MB ≤ 3")
    worst, el_err, lens, els = 0.0, 0.0, [], []
    vis_ok = True
    for sq, tg in zip(d["sequences"], tags):
        X = np.array(sq["truth"])
        V = np.array(sq["visibility"])
        T = X.shape[0]
        ok_shape = (X.shape == (T, 8, 3) and np.array(sq["observed"]).shape == X.shape
                    and V.shape == (T, 8) and set(sq["bones"]) ==
                    {"upper_arm", "forearm", "shoulder_width"})
        if not ok_shape or (single and (T != 1 or sq["motion"] != "single")):
            rep.check(False, f"{os.path.basename(path)}: bad shapes or motion")
            return
        lens.append(T)
        b = sq["bones"]
        for s, e, w in ((g.LS, g.LE, g.LW), (g.RS, g.RE, g.RW)):
            worst = max(worst, np.abs(np.linalg.norm(X[:, e] - X[:, s], axis=1)
                                      - b["upper_arm"]).max(),
                        np.abs(np.linalg.norm(X[:, w] - X[:, e], axis=1) - b["forearm"]).max())
            els.append(elbow_angle(X, s, e, w))
        worst = max(worst, np.abs(np.linalg.norm(X[:, g.LS] - X[:, g.RS], axis=1)
                                  - b["shoulder_width"]).max())
        # The tags' first-frame elbow angles must be the ones in the data.
        el_err = max(el_err, abs(elbow_angle(X[:1], g.LS, g.LE, g.LW)[0] - tg["angles"][0][3]),
                     abs(elbow_angle(X[:1], g.RS, g.RE, g.RW)[0] - tg["angles"][1][3]))
        occ = g.occluded_mask(tg, T)
        flip = np.zeros(T, bool)
        if tg["flip"]:
            flip[tg["flip"][0]:tg["flip"][1]] = True
        swapped = np.zeros((T, 8), bool)
        swapped[flip] = True  # a flip may move an occluded value to the other side
        vis_ok &= bool((V[occ & ~swapped] <= 0.3).all() and (V[~occ & ~swapped] >= 0.9).all())
    rep.check(worst < 3e-4, f"{os.path.basename(path)}: bone lengths and shoulder width "
              f"constant within each sequence and equal to 'bones' (max dev {worst * 1e3:.2f} mm)")
    rep.check(el_err < 0.3, f"{os.path.basename(path)}: tag angles match the data "
              f"(elbow max dev {el_err:.2f}°)")
    rep.check(vis_ok, f"{os.path.basename(path)}: visibility visible ≥ 0.9, occluded ≤ 0.3")
    if not single:
        lens = np.array(lens)
        rep.check(lens.min() >= 60 and lens.max() <= 120,
                  f"holdout_seq: lengths {lens.min()}…{lens.max()} frames (2–4 s at 30 fps)")
    coverage(rep, f"{os.path.basename(path)}: elbow angle from positions",
             np.concatenate(els), 5, 140)
    ang = np.array([t["angles"] for t in tags]).reshape(-1, 4)
    if single:
        for i, (name, lo, hi) in enumerate((("flexion", -30, 150), ("abduction", -35, 120),
                                            ("humeral rotation", -90, 80))):
            coverage(rep, f"holdout_single: {name}", ang[:, i], lo, hi)


def check_proportions(rep, g, seed):
    rng = np.random.default_rng(seed + 77)
    sides, models, wrist, flips = [], [], [], 0
    for tg in g.single_cases(rng, N_PROP_SINGLE)[4]:
        j = [ep["joints"][0] for ep in tg["episodes"]]
        sides.append("both" if len(j) == 2 else j[0])
        models += [ep["model"] for ep in tg["episodes"]]
        wrist += [len(ep["joints"]) == 2 for ep in tg["episodes"]]
        flips += tg["flip"] is not None
    n = N_PROP_SINGLE
    prop(rep, "single: left elbow occluded", sides.count("left_elbow"), n, 0.45)
    prop(rep, "single: right elbow occluded", sides.count("right_elbow"), n, 0.45)
    prop(rep, "single: both elbows occluded", sides.count("both"), n, 0.10)
    for m, p in g.SINGLE_OCC_P.items():
        prop(rep, f"single: occlusion model {m}", models.count(m), len(models), p)
    prop(rep, "single: wrist occluded too", sum(wrist), len(wrist), g.P_WRIST_SINGLE)
    prop(rep, "single: left/right flip", flips, n, g.P_FLIP_SINGLE)

    models, wrist, flips, kinds = [], [], 0, []
    resid = {"noise15": [], "freeze": [], "drift": []}
    for _ in range(N_PROP_SEQ):
        _, kind, X, trunk, _ = g.sample_sequence(rng)
        obs, _, tg = g.observe_sequence(rng, X, trunk)
        kinds.append(kind)
        flips += tg["flip"] is not None
        for ep in tg["episodes"]:
            models.append(ep["model"])
            wrist.append(len(ep["joints"]) == 2)
            j = g.JOINTS.index(ep["joints"][0])
            sl = slice(ep["start"], ep["end"])
            if tg["flip"] and tg["flip"][0] < ep["end"] and ep["start"] < tg["flip"][1]:
                continue  # the flip moved part of this episode to the other side
            if ep["model"] == "noise15":
                resid["noise15"].append(obs[sl, j] - X[sl, j])
            elif ep["model"] == "freeze":
                resid["freeze"].append(np.abs(obs[sl, j] - obs[ep["start"], j]).max())
            else:
                sc = 0.5 * (X[sl, g.LS] + X[sl, g.RS])
                dist = np.linalg.norm((obs[sl, j] - sc)[:, [0, 2]], axis=1)
                resid["drift"].append(dist[-1] - dist[0])
    n = N_PROP_SEQ
    for m, p in g.SEQ_OCC_P.items():
        prop(rep, f"seq: occlusion model {m}", models.count(m), len(models), p)
    prop(rep, "seq: wrist occluded too", sum(wrist), len(wrist), g.P_WRIST_SEQ)
    prop(rep, "seq: left/right flip", flips, n, g.P_FLIP_SEQ)
    for k in g.MOTIONS:
        prop(rep, f"seq: motion {k}", kinds.count(k), n, 1 / len(g.MOTIONS))
    sd = np.concatenate(resid["noise15"]).std()
    rep.check(abs(sd - 0.15) < 0.03, f"seq: noise15 per-axis SD {sd * 100:.1f} cm (stated 15)")
    rep.check(max(resid["freeze"]) == 0.0, "seq: frozen joints hold their value exactly")
    dr = np.array(resid["drift"])
    rep.check((dr > 0).mean() > 0.9,
              f"seq: drift moves away from the body in {(dr > 0).mean() * 100:.0f} % of "
              f"episodes (median +{np.median(dr) * 100:.1f} cm)")


def run_checks(g, seed, fz, out):
    rep = Report()
    with tempfile.TemporaryDirectory() as tmp:
        if out is None or not os.path.exists(os.path.join(out, "holdout_single.json")):
            out = tmp
            g.write_holdouts(out, seed, fz)
        check_file(rep, g, os.path.join(out, "holdout_single.json"), 400, True)
        check_file(rep, g, os.path.join(out, "holdout_seq.json"), 60, False)
        a, b = g.holdout_single(seed, 400, fz), g.holdout_single(seed, 400, fz)
        c = g.holdout_single(seed + 7, 400, fz)
        rep.check(a == b and a != c, "deterministic for a seed, different across seeds")
        on_disk = json.load(open(os.path.join(out, "holdout_single.json")))["sequences"]
        rep.check(on_disk == a[0], "holdout_single.json is what this seed generates")
    check_proportions(rep, g, seed)
    t = g.train_set(seed + 1000, 50, "single", fz)
    rep.check(t["truth"].shape == (50, 8, 3) and t["bones"].shape == (50, 3)
              and t["occluded"][:, [2, 3]].any(axis=1).all(),
              "train npz arrays: shapes, every sample has an occluded elbow")
    print("self-check " + ("passed" if rep.ok else "FAILED"))
    return rep.ok
