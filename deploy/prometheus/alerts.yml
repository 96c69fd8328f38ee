# posebridge alerts. Thresholds are starting points: the SLO is a p99 of 250 ms for
# /v1/frames (about 8 frame times at 30 fps) and 150 ms per teleop command.
groups:
  - name: posebridge
    rules:
      - alert: PosebridgeTargetDown
        expr: up{job="posebridge"} == 0
        for: 1m
        labels: {severity: critical}
        annotations:
          summary: "posebridge {{ $labels.instance }} is not being scraped"

      - alert: PosebridgeHighErrorRate
        expr: |
          sum by (instance) (rate(posebridge_http_requests_total{status=~"5.."}[5m]))
            / sum by (instance) (rate(posebridge_http_requests_total[5m])) > 0.05
          or
          sum by (instance) (rate(posebridge_grpc_requests_total{code=~"internal|unknown|unavailable|deadline_exceeded"}[5m]))
            / sum by (instance) (rate(posebridge_grpc_requests_total[5m])) > 0.05
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "more than 5% of requests fail on {{ $labels.instance }}"

      # Someone is trying credentials (docs/security.md): refusals by reason, never by key.
      - alert: PosebridgeCredentialRefusals
        expr: |
          sum by (instance, reason) (rate(posebridge_auth_refusals_total{reason=~"missing|malformed|unknown_key|bad_secret|forbidden"}[5m])) > 1
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.instance }} refuses {{ $labels.reason }} credentials at more than 1/s"

      - alert: PosebridgeFramesP99OverSLO
        expr: |
          histogram_quantile(0.99, sum by (le, instance) (
            rate(posebridge_http_request_duration_seconds_bucket{route="/v1/frames", status="200"}[5m]))) > 0.25
        for: 10m
        labels: {severity: warning}
        annotations:
          summary: "/v1/frames p99 {{ $value | humanizeDuration }} is over the 250 ms SLO"

      - alert: PosebridgeTeleopP99OverSLO
        expr: |
          histogram_quantile(0.99, sum by (le, instance) (rate(posebridge_teleop_latency_seconds_bucket[5m]))) > 0.15
        for: 10m
        labels: {severity: warning}
        annotations:
          summary: "teleop command p99 {{ $value | humanizeDuration }} is over the 150 ms SLO"

      - alert: PosebridgeQueueSaturated
        expr: max by (instance, model) (posebridge_queue_depth / posebridge_queue_capacity) > 0.8
        for: 2m
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.model }} queue is {{ $value | humanizePercentage }} full on {{ $labels.instance }}"

      - alert: PosebridgeRejecting
        expr: sum by (instance) (rate(posebridge_rejections_total[5m])) > 1
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.instance }} refuses {{ $value | humanize }} requests/s (overload or not ready)"

      - alert: PosebridgeSafetyInterventionSpike
        # Holds and refusals (not the routine velocity/acceleration shaping), at more than
        # 3x their hourly rate and at least one a second.
        expr: |
          sum by (instance) (rate(posebridge_safety_interventions_total{kind=~"held|implausible|implausible_speed|non_finite|low_confidence|singularity_stop|unreachable"}[5m]))
            > 3 * sum by (instance) (rate(posebridge_safety_interventions_total{kind=~"held|implausible|implausible_speed|non_finite|low_confidence|singularity_stop|unreachable"}[1h]))
          and
          sum by (instance) (rate(posebridge_safety_interventions_total{kind=~"held|implausible|implausible_speed|non_finite|low_confidence|singularity_stop|unreachable"}[5m])) > 1
        for: 2m
        labels: {severity: warning}
        annotations:
          summary: "safety interventions spiking on {{ $labels.instance }}"

      - alert: PosebridgeWatchdogHolds
        expr: sum by (instance) (increase(posebridge_teleop_events_total{kind="watchdog"}[5m])) > 5
        labels: {severity: warning}
        annotations:
          summary: "{{ $value | humanize }} teleop watchdog holds in 5 minutes on {{ $labels.instance }}: input is stalling"
