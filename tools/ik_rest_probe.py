"""Issue 17's table measured from outside: every occluded elbow of a hold-out set is posted
to a running server's `POST /v1/keypoints` as a new user would post it, and the elbow it
serves is compared with the generator's truth.

An elbow is scored when the set labels it occluded (visibility < 0.5) with its shoulder
and wrist visible, and it is looked up in the reply under the name it was posted with
(after a left/right repair that is the joint the labels now name). Four requests per
elbow:
- `default`: the frame as observed;
- `true detection`: the occluded elbow's detection replaced by its true position, at
  visibility 0.05 (issue 17's second row);
- `bones`, `bones + true detection`: the same with the set's true bones in the request.

Per condition: mean and p95 error, the mean served `expected_error_m`, and how many
fills the governor would hold at the default `ik.max_expected_error_m` (0.1 m).

    python3 tools/ik_rest_probe.py http://127.0.0.1:8080 tests/fixtures/ik2/holdout_single.json ...

Standard library only, so it runs on any Python 3.
"""

import json
import math
import sys
import urllib.request

CONDITIONS = ["default", "true detection", "bones", "bones + true detection"]


def post(url, body):
    req = urllib.request.Request(
        url + "/v1/keypoints",
        data=json.dumps(body).encode(),
        headers={"content-type": "application/json"},
    )
    with urllib.request.urlopen(req) as r:
        return json.load(r)


def probe(url, path):
    data = json.load(open(path))
    names = data["joints"]
    rows = {c: [] for c in CONDITIONS}
    for seq in data["sequences"]:
        bones = {k: seq["bones"][k] for k in ("upper_arm", "forearm")}
        for truth, observed, vis in zip(seq["truth"], seq["observed"], seq["visibility"]):
            for side in ("left", "right"):
                e, s, w = (names.index(f"{side}_{j}") for j in ("elbow", "shoulder", "wrist"))
                if not (vis[e] < 0.5 and vis[s] >= 0.5 and vis[w] >= 0.5):
                    continue
                for cond in CONDITIONS:
                    keypoints = []
                    for i, name in enumerate(names):
                        p, v = observed[i], vis[i]
                        if i == e and cond.endswith("true detection"):
                            p, v = truth[i], 0.05
                        keypoints.append(
                            {"name": name, "x": p[0], "y": p[1], "z": p[2], "visibility": v}
                        )
                    body = {"keypoints": keypoints}
                    if cond.startswith("bones"):
                        body["bones"] = {"left": bones, "right": bones}
                    reply = post(url, body)
                    j = next(j for j in reply["joints"] if j["name"] == f"{side}_elbow")
                    err = math.dist((j["x"], j["y"], j["z"]), truth[e])
                    rows[cond].append((err, j.get("expected_error_m")))
    return rows


def main():
    url, sets = sys.argv[1], sys.argv[2:]
    print("| set | condition | elbows | mean / p95 mm | mean expected_error_m mm | held (> 0.1 m) |")
    print("|---|---|---|---|---|---|")
    for path in sets:
        for cond, r in probe(url, path).items():
            errs = sorted(x[0] for x in r)
            n = len(errs)
            if n == 0:
                continue
            expected = [x[1] for x in r if x[1] is not None]
            held = sum(1 for x in expected if x > 0.1)
            mean_exp = 1e3 * sum(expected) / len(expected) if expected else float("nan")
            print(
                f"| {path.split('/')[-2]}/{path.split('/')[-1].removesuffix('.json')} | {cond} | {n} "
                f"| {1e3 * sum(errs) / n:.1f} / {1e3 * errs[int(0.95 * (n - 1))]:.1f} "
                f"| {mean_exp:.1f} | {held} ({100 * held / n:.0f} %) |"
            )


if __name__ == "__main__":
    main()
