"""Every metric a Grafana dashboard or a Prometheus rule file names must exist in a
/metrics scrape. Usage: check_metric_names.py METRICS.txt DASHBOARD.json RULES.yml..."""

import json
import re
import sys

import yaml

# Series Prometheus makes itself, not the target.
BUILTIN = {"up", "scrape_duration_seconds", "scrape_samples_scraped"}
FUNCTIONS = {
    "sum", "rate", "increase", "histogram_quantile", "max", "min", "avg", "count", "by",
    "le", "and", "or", "unless", "offset", "without", "on", "ignoring", "group_left",
    "group_right", "humanize", "irate", "abs", "clamp_min", "clamp_max", "topk",
}


def exprs_of_dashboard(d):
    for p in d.get("panels", []):
        for t in p.get("targets", []):
            yield t["expr"]
        yield from exprs_of_dashboard(p)


def exprs_of_rules(r):
    for g in r["groups"]:
        for rule in g["rules"]:
            yield rule["expr"]


def names(expr):
    """The series an expression names, and the labels its by/without clauses group on."""
    grouped = [
        label.strip()
        for clause in re.findall(r"\b(?:by|without)\s*\(([^)]*)\)", expr)
        for label in clause.split(",")
        if label.strip()
    ]
    # Drop grouping clauses, label matchers, strings and ranges, then take identifiers not
    # followed by "(".
    bare = re.sub(r"\b(?:by|without)\s*\([^)]*\)", "", expr)
    bare = re.sub(r"\{[^}]*\}", "", bare)
    bare = re.sub(r'"[^"]*"', "", bare)
    bare = re.sub(r"\[[^\]]*\]", "", bare)
    series = []
    for m in re.finditer(r"\b([a-zA-Z_:][a-zA-Z0-9_:]*)\b(\s*\()?", bare):
        name, call = m.group(1), m.group(2)
        if call or name in FUNCTIONS or re.fullmatch(r"\d+[a-z]*", name):
            continue
        series.append(name)
    return series, grouped


def main():
    scrape, files = sys.argv[1], sys.argv[2:]
    present = set()
    # Labels Prometheus attaches to every scraped series.
    labels = {"instance", "job"}
    for line in open(scrape):
        if line.startswith("# TYPE "):
            _, _, name, kind = line.split()[:4]
            present.add(name)
            if kind == "histogram":
                present.update({name + "_bucket", name + "_sum", name + "_count"})
        elif line and not line.startswith("#"):
            present.add(re.split(r"[{ ]", line, 1)[0])
            labels.update(re.findall(r'[{,]([a-zA-Z_][a-zA-Z0-9_]*)="', line))
    missing, seen = [], set()
    for f in files:
        if f.endswith(".json"):
            exprs = list(exprs_of_dashboard(json.load(open(f))))
        else:
            exprs = list(exprs_of_rules(yaml.safe_load(open(f))))
        if not exprs:
            sys.exit(f"{f}: no expressions found")
        for e in exprs:
            series, grouped = names(e)
            for n in series:
                if n in BUILTIN:
                    continue
                seen.add(n)
                if n not in present:
                    missing.append((f, f"{n} is not in /metrics"))
            for label in grouped:
                if label not in labels:
                    missing.append((f, f"label {label} is on no series in /metrics"))
    if missing:
        for f, what in missing:
            print(f"{f}: {what}", file=sys.stderr)
        sys.exit(1)
    print(f"{len(seen)} metric names checked, all present, and every grouping label exists")


if __name__ == "__main__":
    main()
