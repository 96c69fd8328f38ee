//! The sweep's SVG: throughput against p99 latency.

use crate::RunResult;

/// Throughput (x) against p99 latency (y), one point per run, as a small SVG.
pub fn svg(runs: &[RunResult], label: &str) -> String {
    let (w, h, pad) = (640.0, 400.0, 60.0);
    let max_x = runs.iter().map(|r| r.throughput).fold(1.0, f64::max) * 1.1;
    let max_y = runs.iter().map(|r| r.ok_latency_ms.p99).fold(1.0, f64::max) * 1.1;
    let px = |x: f64| pad + x / max_x * (w - 2.0 * pad);
    let py = |y: f64| h - pad - y / max_y * (h - 2.0 * pad);
    let points: Vec<String> = runs
        .iter()
        .map(|r| format!("{:.1},{:.1}", px(r.throughput), py(r.ok_latency_ms.p99)))
        .collect();
    let mut out = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{pad}\" y=\"24\" font-size=\"14\">posebridge POST /v1/frames: throughput vs p99 latency {label}</text>\n\
         <line x1=\"{pad}\" y1=\"{y0}\" x2=\"{x1}\" y2=\"{y0}\" stroke=\"black\"/>\n\
         <line x1=\"{pad}\" y1=\"{y0}\" x2=\"{pad}\" y2=\"{pad}\" stroke=\"black\"/>\n\
         <text x=\"{xm}\" y=\"{xl}\" text-anchor=\"middle\">successful requests / s (max {max_x:.0})</text>\n\
         <text x=\"16\" y=\"{ym}\" transform=\"rotate(-90 16 {ym})\" text-anchor=\"middle\">p99 latency, ms (max {max_y:.0})</text>\n\
         <polyline fill=\"none\" stroke=\"steelblue\" stroke-width=\"2\" points=\"{pts}\"/>\n",
        y0 = h - pad,
        x1 = w - pad,
        xm = w / 2.0,
        xl = h - 20.0,
        ym = h / 2.0,
        pts = points.join(" "),
        label = xml_escape(label),
    );
    for r in runs {
        let tag = r
            .concurrency
            .map(|c| format!("c={c}"))
            .or(r.rate.map(|q| format!("{q}/s")))
            .unwrap_or_default();
        let (x, y) = (px(r.throughput), py(r.ok_latency_ms.p99));
        out += &format!("<circle cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"4\" fill=\"steelblue\"/><text x=\"{:.1}\" y=\"{:.1}\">{tag}</text>\n", x + 6.0, y - 6.0);
    }
    out + "</svg>\n"
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}
