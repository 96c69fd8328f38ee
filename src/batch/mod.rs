//! The dynamic batcher: one per model.
//!
//! Callers submit one input item with a deadline and await its outputs. Worker threads,
//! each owning one backend (an ONNX Runtime session), take the oldest entry, gather more
//! until the batch reaches `max_batch` or the oldest entry has waited `max_queue_delay`
//! (0: greedy, whatever accumulated while the workers were busy), run them as one batch
//! and route each item's outputs back to its caller. Entries whose caller has gone are
//! skipped; entries past their deadline are answered with [`BatchError::DeadlineExceeded`]
//! without running; a full queue is refused at once with [`BatchError::Overloaded`].
//! [`FaultHook`] makes chosen batches fail as if the backend had (fault drills and the
//! tests of what callers see then); nothing outside the process can arm it.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{bounded, Receiver, RecvTimeoutError, Sender, TryRecvError, TrySendError};
use tokio::sync::oneshot;

use crate::runtime::session::{Model, Output};
use crate::runtime::RuntimeError;

/// A synchronous inference backend. Each worker thread owns one.
pub trait Backend: Send + 'static {
    /// Values in one input item.
    fn item_len(&self) -> usize;
    /// Runs `input` (items back to back) and returns each output for the whole batch.
    fn run(&mut self, input: &[f32]) -> Result<Vec<Output>, RuntimeError>;
}

impl Backend for Model {
    fn item_len(&self) -> usize {
        Model::item_len(self)
    }
    fn run(&mut self, input: &[f32]) -> Result<Vec<Output>, RuntimeError> {
        Model::run(self, input)
    }
}

/// Batching limits of one model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BatchConfig {
    pub max_batch: usize,
    pub max_queue_delay: Duration,
    pub queue_capacity: usize,
    /// Scheduling niceness added to worker threads (Linux; 0 leaves them as they are).
    /// Inference then yields the CPU to the async workers, so refusals, health probes
    /// and metrics answer promptly while every core is busy with models.
    pub worker_nice: i32,
}

/// Lowers the calling thread's scheduling priority by `nice` (Linux only; best effort).
fn lower_thread_priority(nice: i32) {
    #[cfg(target_os = "linux")]
    if nice > 0 {
        // SAFETY: gettid and setpriority take no pointers; on Linux PRIO_PROCESS with a
        // thread id applies to that thread alone.
        let rc = unsafe {
            let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
            let current = libc::getpriority(libc::PRIO_PROCESS, tid);
            libc::setpriority(libc::PRIO_PROCESS, tid, (current + nice).min(19))
        };
        if rc != 0 {
            tracing::warn!(nice, "could not lower the inference thread's priority");
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = nice;
}

/// Why an item got no result.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum BatchError {
    #[error("model {model}: queue full ({capacity} waiting)")]
    Overloaded { model: String, capacity: usize },
    #[error("model {model}: deadline passed after {waited_ms:.1} ms in the queue")]
    DeadlineExceeded { model: String, waited_ms: f64 },
    #[error("model {model}: inference failed: {message}")]
    Backend { model: String, message: String },
    #[error("model {model}: input has {got} values, the model takes {expected}")]
    InputSize {
        model: String,
        got: usize,
        expected: usize,
    },
    #[error("model {model}: the batcher has stopped")]
    Stopped { model: String },
}

/// Makes the next `n` batches a model's workers run fail as a backend failure would
/// (`BatchError::Backend` for every item in them), without calling the backend. Only
/// code in this process can arm it ([`Batcher::faults`]); no configuration, environment
/// variable or request reaches it, and unarmed it costs one atomic load per batch.
#[derive(Clone, Debug, Default)]
pub struct FaultHook(Arc<AtomicUsize>);

impl FaultHook {
    /// The next `n` batches fail (on top of any already armed).
    pub fn fail_next(&self, n: usize) {
        self.0.fetch_add(n, Ordering::AcqRel);
    }

    /// Batches still to fail.
    pub fn armed(&self) -> usize {
        self.0.load(Ordering::Acquire)
    }

    /// Whether this batch is one to fail (and counts it off).
    fn take(&self) -> bool {
        self.0
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| n.checked_sub(1))
            .is_ok()
    }
}

/// One item's share of a batch run.
#[derive(Clone, Debug)]
pub struct ItemResult {
    /// Each output's values for this item, in the backend's output order.
    pub outputs: Vec<Vec<f32>>,
    pub queue_wait: Duration,
    pub compute: Duration,
    pub batch_size: usize,
}

struct Entry {
    input: Vec<f32>,
    enqueued: Instant,
    deadline: Instant,
    reply: oneshot::Sender<Result<ItemResult, BatchError>>,
}

/// The Prometheus series a batcher records into, per model: handed in by the caller
/// (`Metrics::batch_series`), so that the batcher, which sits below the pipelines, does
/// not depend on the registry, which takes label lists from the layers above them.
#[derive(Clone)]
pub struct BatchSeries {
    /// Items waiting, by model.
    pub queue_depth: prometheus::IntGaugeVec,
    /// Seconds an item waited before its batch started, by model.
    pub queue_wait: prometheus::HistogramVec,
    /// Seconds a batch computed, by model.
    pub inference_duration: prometheus::HistogramVec,
    /// Items per batch, by model.
    pub batch_size: prometheus::HistogramVec,
    /// Refused or failed items, by reason.
    pub rejections: prometheus::IntCounterVec,
}

/// The handle callers use; cheap to clone. Dropping the last handle stops the workers.
#[derive(Clone)]
pub struct Batcher {
    inner: Arc<Inner>,
}

struct Inner {
    model: String,
    item_len: usize,
    capacity: usize,
    tx: Option<Sender<Entry>>,
    depth: Arc<AtomicUsize>,
    metrics: BatchSeries,
    faults: FaultHook,
    workers: Vec<JoinHandle<()>>,
}

impl Drop for Inner {
    fn drop(&mut self) {
        // Closing the channel ends every worker loop once the queue is drained.
        self.tx.take();
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

impl Batcher {
    /// Starts one worker thread per backend.
    ///
    /// # Panics
    /// If `backends` is empty or `config` has a zero `max_batch` or `queue_capacity`
    /// (the typed config validates both before this is reached).
    pub fn spawn<B: Backend>(
        model: &str,
        backends: Vec<B>,
        config: BatchConfig,
        metrics: BatchSeries,
    ) -> Self {
        assert!(!backends.is_empty() && config.max_batch > 0 && config.queue_capacity > 0);
        let item_len = backends[0].item_len();
        let (tx, rx) = bounded::<Entry>(config.queue_capacity);
        let depth = Arc::new(AtomicUsize::new(0));
        let faults = FaultHook::default();
        let workers = backends
            .into_iter()
            .enumerate()
            .map(|(i, backend)| {
                let worker = Worker {
                    model: model.to_string(),
                    rx: rx.clone(),
                    config,
                    depth: depth.clone(),
                    metrics: metrics.clone(),
                    faults: faults.clone(),
                };
                // At start-up: a service that cannot start its inference threads has
                // nothing to serve, so it stops here with the OS's reason.
                #[allow(clippy::expect_used)]
                std::thread::Builder::new()
                    .name(format!("infer-{model}-{i}"))
                    .spawn(move || {
                        lower_thread_priority(worker.config.worker_nice);
                        worker.run(backend)
                    })
                    .expect("spawning an inference thread")
            })
            .collect();
        Self {
            inner: Arc::new(Inner {
                model: model.to_string(),
                item_len,
                capacity: config.queue_capacity,
                tx: Some(tx),
                depth,
                metrics,
                faults,
                workers,
            }),
        }
    }

    /// The model this batcher serves.
    pub fn model(&self) -> &str {
        &self.inner.model
    }

    /// Values one input item must hold.
    pub fn item_len(&self) -> usize {
        self.inner.item_len
    }

    /// This model's fault hook (see [`FaultHook`]).
    pub fn faults(&self) -> &FaultHook {
        &self.inner.faults
    }

    /// Entries waiting now.
    pub fn depth(&self) -> usize {
        self.inner.depth.load(Ordering::Relaxed)
    }

    /// Queues one item and waits for its outputs. Dropping the returned future withdraws
    /// the item: a worker that reaches it skips it.
    pub async fn infer(
        &self,
        input: Vec<f32>,
        deadline: Instant,
    ) -> Result<ItemResult, BatchError> {
        let inner = &self.inner;
        let model = || inner.model.clone();
        if input.len() != inner.item_len {
            return Err(BatchError::InputSize {
                model: model(),
                got: input.len(),
                expected: inner.item_len,
            });
        }
        let (reply, rx) = oneshot::channel();
        let entry = Entry {
            input,
            enqueued: Instant::now(),
            deadline,
            reply,
        };
        let tx = inner
            .tx
            .as_ref()
            .ok_or_else(|| BatchError::Stopped { model: model() })?;
        inner.depth.fetch_add(1, Ordering::Relaxed);
        match tx.try_send(entry) {
            Ok(()) => {}
            Err(e) => {
                inner.depth.fetch_sub(1, Ordering::Relaxed);
                return Err(match e {
                    TrySendError::Full(_) => {
                        inner
                            .metrics
                            .rejections
                            .with_label_values(&["queue_full"])
                            .inc();
                        BatchError::Overloaded {
                            model: model(),
                            capacity: inner.capacity,
                        }
                    }
                    TrySendError::Disconnected(_) => BatchError::Stopped { model: model() },
                });
            }
        }
        inner
            .metrics
            .queue_depth
            .with_label_values(&[&inner.model])
            .set(self.depth() as i64);
        rx.await
            .unwrap_or_else(|_| Err(BatchError::Stopped { model: model() }))
    }
}

struct Worker {
    model: String,
    rx: Receiver<Entry>,
    config: BatchConfig,
    depth: Arc<AtomicUsize>,
    metrics: BatchSeries,
    faults: FaultHook,
}

impl Worker {
    fn run<B: Backend>(self, mut backend: B) {
        while let Some(batch) = self.next_batch() {
            self.execute(&mut backend, batch);
        }
    }

    /// Blocks for the oldest entry, then gathers more until the batch is full or the
    /// oldest entry's delay is spent. `None` once the queue is closed and empty.
    fn next_batch(&self) -> Option<Vec<Entry>> {
        let first = self.rx.recv().ok()?;
        let cut_at = first.enqueued + self.config.max_queue_delay;
        let mut batch = vec![first];
        while batch.len() < self.config.max_batch {
            match self.rx.try_recv() {
                Ok(e) => batch.push(e),
                Err(TryRecvError::Disconnected) => break,
                Err(TryRecvError::Empty) => match self.rx.recv_deadline(cut_at) {
                    Ok(e) => batch.push(e),
                    Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => break,
                },
            }
        }
        self.depth.fetch_sub(batch.len(), Ordering::Relaxed);
        self.metrics
            .queue_depth
            .with_label_values(&[&self.model])
            .set(self.depth.load(Ordering::Relaxed) as i64);
        Some(batch)
    }

    fn execute<B: Backend>(&self, backend: &mut B, batch: Vec<Entry>) {
        let now = Instant::now();
        let mut live = Vec::with_capacity(batch.len());
        for entry in batch {
            let waited = now.duration_since(entry.enqueued);
            self.metrics
                .queue_wait
                .with_label_values(&[&self.model])
                .observe(waited.as_secs_f64());
            if entry.reply.is_closed() {
                self.metrics
                    .rejections
                    .with_label_values(&["cancelled"])
                    .inc();
            } else if now > entry.deadline {
                self.metrics
                    .rejections
                    .with_label_values(&["deadline"])
                    .inc();
                let _ = entry.reply.send(Err(BatchError::DeadlineExceeded {
                    model: self.model.clone(),
                    waited_ms: waited.as_secs_f64() * 1e3,
                }));
            } else {
                live.push((entry, waited));
            }
        }
        if live.is_empty() {
            return;
        }
        let n = live.len();
        let input: Vec<f32> = if n == 1 {
            std::mem::take(&mut live[0].0.input)
        } else {
            live.iter()
                .flat_map(|(e, _)| e.input.iter().copied())
                .collect()
        };
        let started = Instant::now();
        let result = if self.faults.take() {
            Err(RuntimeError::Session {
                model: self.model.clone(),
                message: "injected fault (batch::FaultHook)".to_string(),
            })
        } else {
            backend.run(&input)
        };
        let compute = started.elapsed();
        self.metrics
            .inference_duration
            .with_label_values(&[&self.model])
            .observe(compute.as_secs_f64());
        self.metrics
            .batch_size
            .with_label_values(&[&self.model])
            .observe(n as f64);
        match result {
            Ok(outputs) => {
                if n == 1 {
                    // A batch of one owns the whole output: hand it over without a copy.
                    if let Some((entry, waited)) = live.pop() {
                        let outputs = outputs.into_iter().map(|o| o.data).collect();
                        let _ = entry.reply.send(Ok(ItemResult {
                            outputs,
                            queue_wait: waited,
                            compute,
                            batch_size: 1,
                        }));
                    }
                    return;
                }
                for (i, (entry, waited)) in live.into_iter().enumerate() {
                    let item = ItemResult {
                        outputs: outputs.iter().map(|o| o.item(i).to_vec()).collect(),
                        queue_wait: waited,
                        compute,
                        batch_size: n,
                    };
                    let _ = entry.reply.send(Ok(item));
                }
            }
            Err(e) => {
                tracing::error!(model = %self.model, batch = n, error = %e, "inference failed");
                self.metrics
                    .rejections
                    .with_label_values(&["inference_error"])
                    .inc();
                for (entry, _) in live {
                    let _ = entry.reply.send(Err(BatchError::Backend {
                        model: self.model.clone(),
                        message: e.to_string(),
                    }));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    /// Doubles its input; records batch sizes; fails when an item starts with NaN.
    struct Doubler {
        sizes: Arc<Mutex<Vec<usize>>>,
        delay: Duration,
    }

    impl Backend for Doubler {
        fn item_len(&self) -> usize {
            2
        }
        fn run(&mut self, input: &[f32]) -> Result<Vec<Output>, RuntimeError> {
            std::thread::sleep(self.delay);
            self.sizes.lock().unwrap().push(input.len() / 2);
            if input.iter().any(|v| v.is_nan()) {
                return Err(RuntimeError::Session {
                    model: "double".into(),
                    message: "nan".into(),
                });
            }
            let n = input.len() / 2;
            Ok(vec![Output {
                shape: vec![n, 2],
                data: input.iter().map(|v| v * 2.0).collect(),
            }])
        }
    }

    fn batcher(
        workers: usize,
        config: BatchConfig,
        delay: Duration,
    ) -> (Batcher, Arc<Mutex<Vec<usize>>>) {
        let sizes = Arc::new(Mutex::new(Vec::new()));
        let backends = (0..workers)
            .map(|_| Doubler {
                sizes: sizes.clone(),
                delay,
            })
            .collect();
        (
            Batcher::spawn(
                "double",
                backends,
                config,
                crate::metrics::Metrics::new(&[]).batch_series(),
            ),
            sizes,
        )
    }

    fn far() -> Instant {
        Instant::now() + Duration::from_secs(30)
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
    async fn concurrent_items_are_batched_and_routed_back() {
        let config = BatchConfig {
            max_batch: 8,
            max_queue_delay: Duration::from_millis(20),
            queue_capacity: 64,
            worker_nice: 0,
        };
        let (b, sizes) = batcher(1, config, Duration::from_millis(5));
        let tasks: Vec<_> = (0..32)
            .map(|i| {
                let b = b.clone();
                tokio::spawn(async move { (i, b.infer(vec![i as f32, -(i as f32)], far()).await) })
            })
            .collect();
        for t in tasks {
            let (i, r) = t.await.unwrap();
            assert_eq!(r.unwrap().outputs[0], vec![2.0 * i as f32, -2.0 * i as f32]);
        }
        let sizes = sizes.lock().unwrap();
        assert_eq!(sizes.iter().sum::<usize>(), 32);
        assert!(sizes.iter().all(|&s| s <= 8));
        assert!(
            sizes.iter().any(|&s| s > 1),
            "some items shared a run: {sizes:?}"
        );
    }

    #[tokio::test]
    async fn full_queue_is_refused_at_once() {
        let config = BatchConfig {
            max_batch: 1,
            max_queue_delay: Duration::ZERO,
            queue_capacity: 1,
            worker_nice: 0,
        };
        let (b, _) = batcher(1, config, Duration::from_millis(200));
        // One running, one queued, the third refused.
        let b1 = b.clone();
        let running = tokio::spawn(async move { b1.infer(vec![1.0, 1.0], far()).await });
        tokio::time::sleep(Duration::from_millis(50)).await;
        let b2 = b.clone();
        let queued = tokio::spawn(async move { b2.infer(vec![2.0, 2.0], far()).await });
        tokio::time::sleep(Duration::from_millis(20)).await;
        let refused = b.infer(vec![3.0, 3.0], far()).await;
        assert!(
            matches!(refused, Err(BatchError::Overloaded { capacity: 1, .. })),
            "{refused:?}"
        );
        assert!(running.await.unwrap().is_ok() && queued.await.unwrap().is_ok());
    }

    #[tokio::test]
    async fn expired_and_cancelled_entries_do_not_run() {
        let config = BatchConfig {
            max_batch: 4,
            max_queue_delay: Duration::ZERO,
            queue_capacity: 8,
            worker_nice: 0,
        };
        let (b, sizes) = batcher(1, config, Duration::from_millis(100));
        let b1 = b.clone();
        let busy = tokio::spawn(async move { b1.infer(vec![1.0, 1.0], far()).await });
        tokio::time::sleep(Duration::from_millis(20)).await;
        let expired = b.infer(vec![2.0, 2.0], Instant::now() + Duration::from_millis(10));
        let b3 = b.clone();
        let cancelled = tokio::spawn(async move { b3.infer(vec![3.0, 3.0], far()).await });
        tokio::time::sleep(Duration::from_millis(10)).await;
        cancelled.abort();
        assert!(matches!(
            expired.await,
            Err(BatchError::DeadlineExceeded { .. })
        ));
        assert!(busy.await.unwrap().is_ok());
        assert_eq!(
            *sizes.lock().unwrap(),
            vec![1],
            "neither the expired nor the cancelled item ran"
        );
    }

    #[tokio::test]
    async fn a_failing_batch_fails_only_itself() {
        let config = BatchConfig {
            max_batch: 1,
            max_queue_delay: Duration::ZERO,
            queue_capacity: 8,
            worker_nice: 0,
        };
        let (b, _) = batcher(1, config, Duration::ZERO);
        let bad = b.infer(vec![f32::NAN, 0.0], far()).await;
        assert!(matches!(bad, Err(BatchError::Backend { .. })));
        assert_eq!(
            b.infer(vec![1.0, 2.0], far()).await.unwrap().outputs[0],
            vec![2.0, 4.0]
        );
        let wrong = b.infer(vec![1.0], far()).await;
        assert!(matches!(
            wrong,
            Err(BatchError::InputSize {
                got: 1,
                expected: 2,
                ..
            })
        ));
    }
}
