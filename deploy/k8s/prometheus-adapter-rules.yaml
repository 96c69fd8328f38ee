# prometheus-adapter rules (its values.yaml `rules.custom`), not part of the kustomization:
# exposes the per-pod p90 queue wait that the API's HPA scales on.
rules:
  custom:
    - seriesQuery: 'posebridge_queue_wait_seconds_bucket{namespace!="",pod!=""}'
      resources:
        overrides:
          namespace: {resource: namespace}
          pod: {resource: pod}
      name:
        as: posebridge_queue_wait_p90_seconds
      metricsQuery: >-
        histogram_quantile(0.9, sum by (le, <<.GroupBy>>)
        (rate(posebridge_queue_wait_seconds_bucket{<<.LabelMatchers>>}[2m])))
