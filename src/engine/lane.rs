//! The teleop lane: the pose models' own sessions for streams, each run on
//! `runtime.teleop_threads` intra-op threads, so that with one operator a frame
//! uses every core instead of one (the REST pool runs one thread per session, which is
//! what maximises frames per second, not the time of one frame). Its queue is its own, so
//! a stream's frame never waits behind REST frames; its workers keep normal priority,
//! ahead of the REST pool's (`runtime.worker_nice`). Beyond `runtime.teleop_lane_streams`
//! open streams, streams go back to the pool: then the cores are all busy anyway and one
//! frame per core holds more streams at 30 fps.

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use super::models::{runtime_options, MODELS};
use super::EngineError;
use crate::batch::{BatchConfig, Batcher};
use crate::config::Config;
use crate::metrics::Metrics;
use crate::runtime::backend::Runtime;
use crate::runtime::manifest::Manifest;

/// The suffix of the lane's batcher names (`pose_landmark_full/teleop`), which label
/// its metrics and errors apart from the pool's.
pub const LANE_SUFFIX: &str = "/teleop";

/// The lane's detector and landmark batchers: one session each with
/// `runtime.teleop_threads` threads. `None` when `teleop_threads = 0`.
pub(super) fn spawn(
    runtime: &Runtime,
    config: &Config,
    dir: &Path,
    manifest: &Manifest,
    metrics: &Arc<Metrics>,
) -> Result<Option<[Batcher; 2]>, EngineError> {
    let threads = config.runtime.teleop_threads;
    if threads == 0 {
        return Ok(None);
    }
    let mut options = runtime_options(config);
    options.session.intra_threads = threads;
    let batch = BatchConfig {
        // A stream has one frame in flight at a time: nothing to batch.
        max_batch: 1,
        max_queue_delay: Duration::ZERO,
        queue_capacity: config.batching.queue_capacity,
        // Streams are the latency-first path: their inference is not niced below HTTP's
        // and runs ahead of the REST pool's niced workers.
        worker_nice: 0,
    };
    let load = |name: &str| -> Result<Batcher, EngineError> {
        let spec = MODELS
            .iter()
            .find(|s| s.name == name)
            .ok_or_else(|| EngineError::internal(format!("model {name} is not in the table")))?;
        let session = runtime.load(dir, manifest, spec.name, spec.outputs, spec.role, &options)?;
        let label = format!("{}{LANE_SUFFIX}", spec.name);
        Ok(Batcher::spawn(
            &label,
            vec![session],
            batch,
            metrics.batch_series(),
        ))
    };
    Ok(Some([
        load(super::POSE_DETECTOR)?,
        load(super::POSE_LANDMARKS)?,
    ]))
}

/// A stream's place among the open streams, held by its perception; dropping it frees
/// the place. While few are held, streams run on the lane.
#[derive(Debug)]
pub struct StreamSlot {
    open: Arc<AtomicUsize>,
}

impl StreamSlot {
    pub(super) fn take(open: &Arc<AtomicUsize>) -> Self {
        open.fetch_add(1, Ordering::Relaxed);
        Self { open: open.clone() }
    }
}

impl Drop for StreamSlot {
    fn drop(&mut self) {
        self.open.fetch_sub(1, Ordering::Relaxed);
    }
}
