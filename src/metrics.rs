//! The Prometheus registry. Every series is created at start-up (label values that are
//! known up front are pre-initialised), so dashboards and alerts see them before the
//! first request.

use prometheus::{
    Encoder, HistogramOpts, HistogramVec, IntCounterVec, IntGauge, IntGaugeVec, Opts, Registry,
    TextEncoder,
};

/// Latency buckets in seconds, from sub-millisecond to a few seconds.
const LATENCY_BUCKETS: &[f64] = &[
    0.0005, 0.001, 0.0025, 0.005, 0.0075, 0.01, 0.015, 0.02, 0.03, 0.05, 0.075, 0.1, 0.25, 0.5,
    1.0, 2.5, 5.0,
];
const BATCH_BUCKETS: &[f64] = &[1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 32.0];

/// Rejection reasons, pre-initialised.
pub const REJECTION_REASONS: &[&str] = &[
    "queue_full",
    "deadline",
    "cancelled",
    "inference_error",
    "not_ready",
    "memory_budget",
];
/// Pipeline stages timed per request.
pub const STAGES: &[&str] = &["decode", "detect", "landmarks", "ik", "hands", "total"];
/// HTTP routes (matched paths), pre-initialised with status 200.
pub const ROUTES: &[&str] = &[
    "/v1/frames",
    "/v1/keypoints",
    "/v1/robots",
    "/v1/urdf/{robot}",
    "/v1/robots/{robot_id}/frames",
    "/v1/robots/{robot_id}/keypoints",
    "/v1/robots/{robot_id}/operate",
    "/v1/robots/{robot_id}/replica",
    "/v1/models",
    "/healthz",
    "/readyz",
    "/metrics",
];

/// All series of the service.
pub struct Metrics {
    pub registry: Registry,
    pub http_requests: IntCounterVec,
    pub http_duration: HistogramVec,
    pub stage_duration: HistogramVec,
    pub inference_duration: HistogramVec,
    pub batch_size: HistogramVec,
    pub queue_depth: IntGaugeVec,
    pub queue_capacity: IntGaugeVec,
    pub queue_wait: HistogramVec,
    pub rejections: IntCounterVec,
    pub ik_fills: IntCounterVec,
    pub ik_sides: IntCounterVec,
    pub safety_interventions: IntCounterVec,
    pub ready: IntGauge,
    pub build_info: IntGaugeVec,
    pub grpc_requests: IntCounterVec,
    pub teleop_sessions: IntGauge,
    pub teleop_latency: HistogramVec,
    pub teleop_dropped: IntCounterVec,
    pub teleop_events: IntCounterVec,
    pub operator_attach: IntCounterVec,
    pub operator_detach: IntCounterVec,
}

/// Operator attach outcomes, pre-initialised.
pub const OPERATOR_ATTACH: &[&str] = &["attached", "taken_over", "refused"];
/// Why operators detached, pre-initialised: they left, another took over, they did not
/// read their results.
pub const OPERATOR_DETACH: &[&str] = &["left", "taken_over", "slow"];

/// gRPC methods, pre-initialised with code `ok`.
pub const GRPC_METHODS: &[&str] = &[
    "AnalyzeFrame",
    "FillKeypoints",
    "ListRobots",
    "ListModels",
    "StopAll",
    "Teleop.Stream",
];
/// Teleop session events, pre-initialised (checked against `SessionEvent` in
/// tests/it/labels.rs).
pub const TELEOP_EVENTS: &[&str] = &[
    "tracking_lost",
    "tracking_found",
    "watchdog",
    "estop",
    "resumed",
    "shutdown",
    "input_rejected",
    "taken_over",
    "tracking_error",
    "idle_timeout",
    "engaged",
    "operator_attached",
    "operator_detached",
];

// The series are constants: a bad name, bucket list or a duplicate is a programming error
// that panics at start-up in every test, never a condition input can cause.
#[allow(clippy::expect_used)]
fn histogram(name: &str, help: &str, labels: &[&str], buckets: &[f64]) -> HistogramVec {
    HistogramVec::new(
        HistogramOpts::new(name, help).buckets(buckets.to_vec()),
        labels,
    )
    .expect("valid histogram")
}

impl Metrics {
    /// Creates and registers every series; `models` pre-initialises the per-model ones.
    #[allow(clippy::expect_used)] // constant series, as for `histogram`
    pub fn new(models: &[&str]) -> Self {
        let registry = Registry::new();
        let m = Self {
            http_requests: IntCounterVec::new(
                Opts::new(
                    "posebridge_http_requests_total",
                    "HTTP requests by matched route and status.",
                ),
                &["route", "status"],
            )
            .expect("valid counter"),
            http_duration: histogram(
                "posebridge_http_request_duration_seconds",
                "HTTP request duration by matched route and status.",
                &["route", "status"],
                LATENCY_BUCKETS,
            ),
            stage_duration: histogram(
                "posebridge_stage_duration_seconds",
                "Duration of each pipeline stage per request.",
                &["stage"],
                LATENCY_BUCKETS,
            ),
            inference_duration: histogram(
                "posebridge_inference_duration_seconds",
                "Duration of one batched model run.",
                &["model"],
                LATENCY_BUCKETS,
            ),
            batch_size: histogram(
                "posebridge_batch_size",
                "Items per model run.",
                &["model"],
                BATCH_BUCKETS,
            ),
            queue_depth: IntGaugeVec::new(
                Opts::new(
                    "posebridge_queue_depth",
                    "Items waiting in a model's batch queue.",
                ),
                &["model"],
            )
            .expect("valid gauge"),
            queue_capacity: IntGaugeVec::new(
                Opts::new(
                    "posebridge_queue_capacity",
                    "Items a model's batch queue holds before refusing (batching.queue_capacity).",
                ),
                &["model"],
            )
            .expect("valid gauge"),
            queue_wait: histogram(
                "posebridge_queue_wait_seconds",
                "Time an item waited in a model's queue before its batch ran.",
                &["model"],
                LATENCY_BUCKETS,
            ),
            rejections: IntCounterVec::new(
                Opts::new(
                    "posebridge_rejections_total",
                    "Work refused or dropped, by reason.",
                ),
                &["reason"],
            )
            .expect("valid counter"),
            ik_fills: IntCounterVec::new(
                Opts::new(
                    "posebridge_ik_fills_total",
                    "Occluded joints filled or held, by source.",
                ),
                &["source"],
            )
            .expect("valid counter"),
            ik_sides: IntCounterVec::new(
                Opts::new(
                    "posebridge_ik_sides_total",
                    "Frames whose left/right labels were exchanged before the fill (shoulders, arms, both, or the whole body: mirror), or left alone though an exchange was likelier (ambiguous).",
                ),
                &["verdict"],
            )
            .expect("valid counter"),
            safety_interventions: IntCounterVec::new(
                Opts::new(
                    "posebridge_safety_interventions_total",
                    "Commands the governor changed, by kind.",
                ),
                &["kind"],
            )
            .expect("valid counter"),
            ready: IntGauge::new(
                "posebridge_ready",
                "1 once the models are loaded and warmed.",
            )
            .expect("valid gauge"),
            build_info: IntGaugeVec::new(
                Opts::new(
                    "posebridge_build_info",
                    "Build information; the value is always 1.",
                ),
                &["version"],
            )
            .expect("valid gauge"),
            grpc_requests: IntCounterVec::new(
                Opts::new(
                    "posebridge_grpc_requests_total",
                    "gRPC calls by method and status code.",
                ),
                &["method", "code"],
            )
            .expect("valid counter"),
            teleop_sessions: IntGauge::new(
                "posebridge_teleop_active_sessions",
                "Teleop streams currently open.",
            )
            .expect("valid gauge"),
            teleop_latency: histogram(
                "posebridge_teleop_latency_seconds",
                "Per-stream time from an input's receipt to its command being sent, by whether the ROI was tracked.",
                &["tracked"],
                LATENCY_BUCKETS,
            ),
            teleop_dropped: IntCounterVec::new(
                Opts::new(
                    "posebridge_teleop_dropped_inputs_total",
                    "Teleop inputs replaced by a newer one before they were processed.",
                ),
                &["kind"],
            )
            .expect("valid counter"),
            teleop_events: IntCounterVec::new(
                Opts::new(
                    "posebridge_teleop_events_total",
                    "Teleop session events, by kind.",
                ),
                &["kind"],
            )
            .expect("valid counter"),
            operator_attach: IntCounterVec::new(
                Opts::new(
                    "posebridge_operator_attach_total",
                    "Operator station attach attempts, by result (attached, taken_over, refused).",
                ),
                &["result"],
            )
            .expect("valid counter"),
            operator_detach: IntCounterVec::new(
                Opts::new(
                    "posebridge_operator_detach_total",
                    "Operator station detaches, by reason (left, taken_over, slow).",
                ),
                &["reason"],
            )
            .expect("valid counter"),
            registry,
        };
        let collectors: Vec<Box<dyn prometheus::core::Collector>> = vec![
            Box::new(m.http_requests.clone()),
            Box::new(m.http_duration.clone()),
            Box::new(m.stage_duration.clone()),
            Box::new(m.inference_duration.clone()),
            Box::new(m.batch_size.clone()),
            Box::new(m.queue_depth.clone()),
            Box::new(m.queue_capacity.clone()),
            Box::new(m.queue_wait.clone()),
            Box::new(m.rejections.clone()),
            Box::new(m.ik_fills.clone()),
            Box::new(m.ik_sides.clone()),
            Box::new(m.safety_interventions.clone()),
            Box::new(m.ready.clone()),
            Box::new(m.build_info.clone()),
            Box::new(m.grpc_requests.clone()),
            Box::new(m.teleop_sessions.clone()),
            Box::new(m.teleop_latency.clone()),
            Box::new(m.teleop_dropped.clone()),
            Box::new(m.teleop_events.clone()),
            Box::new(m.operator_attach.clone()),
            Box::new(m.operator_detach.clone()),
        ];
        for c in collectors {
            m.registry.register(c).expect("unique metric names");
        }
        #[cfg(target_os = "linux")]
        m.registry
            .register(Box::new(
                prometheus::process_collector::ProcessCollector::for_self(),
            ))
            .expect("process collector registers once");
        for model in models {
            m.inference_duration.with_label_values(&[model]);
            m.batch_size.with_label_values(&[model]);
            m.queue_depth.with_label_values(&[model]);
            m.queue_wait.with_label_values(&[model]);
        }
        for reason in REJECTION_REASONS {
            m.rejections.with_label_values(&[reason]);
        }
        for kind in crate::safety::governor::Intervention::ALL {
            m.safety_interventions.with_label_values(&[kind.as_str()]);
        }
        for flag in crate::robot::retarget::Flag::ALL {
            m.safety_interventions.with_label_values(&[flag.as_str()]);
        }
        for method in GRPC_METHODS {
            m.grpc_requests.with_label_values(&[method, "ok"]);
        }
        for tracked in ["true", "false"] {
            m.teleop_latency.with_label_values(&[tracked]);
        }
        for kind in ["frame", "keypoints"] {
            m.teleop_dropped.with_label_values(&[kind]);
        }
        for kind in TELEOP_EVENTS {
            m.teleop_events.with_label_values(&[kind]);
        }
        for result in OPERATOR_ATTACH {
            m.operator_attach.with_label_values(&[result]);
        }
        for reason in OPERATOR_DETACH {
            m.operator_detach.with_label_values(&[reason]);
        }
        for source in crate::ik::fill::JointSource::FILLED {
            m.ik_fills.with_label_values(&[source.as_str()]);
        }
        for verdict in ["shoulders", "arms", "both", "mirror", "ambiguous"] {
            m.ik_sides.with_label_values(&[verdict]);
        }
        for stage in STAGES {
            m.stage_duration.with_label_values(&[stage]);
        }
        for route in ROUTES {
            m.http_requests.with_label_values(&[route, "200"]);
            m.http_duration.with_label_values(&[route, "200"]);
        }
        m.build_info
            .with_label_values(&[env!("CARGO_PKG_VERSION")])
            .set(1);
        m
    }

    /// The series the batchers record into.
    pub fn batch_series(&self) -> crate::batch::BatchSeries {
        crate::batch::BatchSeries {
            queue_depth: self.queue_depth.clone(),
            queue_wait: self.queue_wait.clone(),
            inference_duration: self.inference_duration.clone(),
            batch_size: self.batch_size.clone(),
            rejections: self.rejections.clone(),
        }
    }

    /// The registry in Prometheus text exposition format.
    pub fn render(&self) -> String {
        let mut out = Vec::new();
        if let Err(e) = TextEncoder::new().encode(&self.registry.gather(), &mut out) {
            tracing::error!(error = %e, "encoding the metrics failed");
        }
        String::from_utf8_lossy(&out).into_owned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn series_exist_before_any_request() {
        let text = Metrics::new(&["pose_detection"]).render();
        for needle in [
            "posebridge_queue_depth{model=\"pose_detection\"} 0",
            "posebridge_rejections_total{reason=\"queue_full\"} 0",
            "posebridge_stage_duration_seconds_bucket{stage=\"detect\",le=\"0.005\"} 0",
            "posebridge_build_info{version=",
        ] {
            assert!(text.contains(needle), "missing {needle}");
        }
    }
}
