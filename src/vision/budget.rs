//! The process-wide budget of decoded bytes. A frame's decode peak is known from its
//! header ([`crate::vision::image::probe`]) before any pixel buffer exists; the frame
//! reserves that many bytes here and holds them until its result is ready. Concurrent
//! large frames therefore wait their turn (first come, first served) or are refused when
//! their deadline passes, instead of decoding side by side past the memory limit.

use std::sync::Arc;
use std::time::Instant;

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

/// The budget's accounting unit: 64 KiB, so a 4 GiB budget is 65 536 permits.
const UNIT: u64 = 64 << 10;

/// Why a frame could not get its decode memory.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum BudgetError {
    /// More than the whole budget: waiting would never help.
    #[error("decoding needs {needed} bytes, more than the whole decode budget of {budget}")]
    TooLarge { needed: u64, budget: u64 },
    /// The budget stayed full until the request's deadline.
    #[error("the decode memory budget ({budget} bytes) stayed full until the deadline")]
    Exhausted { needed: u64, budget: u64 },
}

/// A byte budget shared by every request of the process.
#[derive(Clone, Debug)]
pub struct MemoryBudget {
    permits: Arc<Semaphore>,
    units: u32,
}

/// Bytes held against the budget; returned when dropped.
#[derive(Debug)]
pub struct Reservation {
    _permit: Option<OwnedSemaphorePermit>,
    bytes: u64,
}

impl Reservation {
    /// The bytes held (rounded up to the budget's 64 KiB unit).
    pub fn bytes(&self) -> u64 {
        self.bytes
    }
}

fn units_for(bytes: u64) -> u64 {
    bytes.div_ceil(UNIT)
}

impl MemoryBudget {
    /// A budget of `bytes` (rounded down to 64 KiB, at most 256 TiB).
    pub fn new(bytes: u64) -> Self {
        let units = (bytes / UNIT).min(u64::from(u32::MAX >> 4)) as u32;
        Self {
            permits: Arc::new(Semaphore::new(units as usize)),
            units,
        }
    }

    /// The whole budget in bytes.
    pub fn total(&self) -> u64 {
        u64::from(self.units) * UNIT
    }

    /// Bytes not reserved right now.
    pub fn available(&self) -> u64 {
        self.permits.available_permits() as u64 * UNIT
    }

    /// Reserves `bytes`, waiting behind earlier reservations until `deadline`.
    ///
    /// ```
    /// # tokio::runtime::Builder::new_current_thread().enable_time().build().unwrap().block_on(async {
    /// use std::time::{Duration, Instant};
    /// use posebridge::vision::budget::{BudgetError, MemoryBudget};
    /// let budget = MemoryBudget::new(1 << 20); // 1 MiB
    /// let soon = Instant::now() + Duration::from_millis(20);
    /// let held = budget.reserve(1 << 20, soon).await.unwrap(); // exactly the budget: fits
    /// assert_eq!(budget.available(), 0);
    /// // Full until the deadline: refused, not queued forever.
    /// assert!(matches!(budget.reserve(1, soon).await, Err(BudgetError::Exhausted { .. })));
    /// drop(held);
    /// assert_eq!(budget.available(), 1 << 20);
    /// // One byte over the whole budget can never fit.
    /// assert!(matches!(budget.reserve((1 << 20) + 1, soon).await, Err(BudgetError::TooLarge { .. })));
    /// // Nothing to decode takes nothing.
    /// assert_eq!(budget.reserve(0, soon).await.unwrap().bytes(), 0);
    /// # });
    /// ```
    pub async fn reserve(&self, bytes: u64, deadline: Instant) -> Result<Reservation, BudgetError> {
        let units = self.units_checked(bytes)?;
        if units == 0 {
            return Ok(Reservation {
                _permit: None,
                bytes: 0,
            });
        }
        let acquire = self.permits.clone().acquire_many_owned(units);
        match tokio::time::timeout_at(deadline.into(), acquire).await {
            Ok(Ok(permit)) => Ok(Reservation {
                _permit: Some(permit),
                bytes: u64::from(units) * UNIT,
            }),
            // The semaphore is never closed; a closed one reads as full.
            Ok(Err(_)) | Err(_) => Err(BudgetError::Exhausted {
                needed: bytes,
                budget: self.total(),
            }),
        }
    }

    /// Reserves `bytes` now or refuses (for callers that must not wait).
    pub fn try_reserve(&self, bytes: u64) -> Result<Reservation, BudgetError> {
        let units = self.units_checked(bytes)?;
        if units == 0 {
            return Ok(Reservation {
                _permit: None,
                bytes: 0,
            });
        }
        match self.permits.clone().try_acquire_many_owned(units) {
            Ok(permit) => Ok(Reservation {
                _permit: Some(permit),
                bytes: u64::from(units) * UNIT,
            }),
            Err(_) => Err(BudgetError::Exhausted {
                needed: bytes,
                budget: self.total(),
            }),
        }
    }

    fn units_checked(&self, bytes: u64) -> Result<u32, BudgetError> {
        let units = units_for(bytes);
        if units > u64::from(self.units) {
            return Err(BudgetError::TooLarge {
                needed: bytes,
                budget: self.total(),
            });
        }
        Ok(units as u32)
    }
}

/// Makes glibc's `malloc`, which the C code uses (libjpeg's coefficient buffers, ONNX
/// Runtime), hand large blocks back at once: a fixed 1 MiB mmap threshold (glibc otherwise
/// raises it up to 32 MiB after the first large free, after which multi-megabyte buffers
/// live in arenas that are rarely trimmed) and trimming above 8 MiB of free heap top.
/// Rust's allocations go through jemalloc (`main.rs`).
pub fn tune_c_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; called before other threads start.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 8 << 20);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[tokio::test]
    async fn waiters_are_served_in_order_as_memory_returns() {
        let budget = MemoryBudget::new(10 * UNIT);
        let far = Instant::now() + Duration::from_secs(5);
        let a = budget.reserve(6 * UNIT, far).await.unwrap();
        let b2 = budget.clone();
        let waiter =
            tokio::spawn(async move { b2.reserve(8 * UNIT, far).await.map(|r| r.bytes()) });
        tokio::time::sleep(Duration::from_millis(20)).await;
        // A small request behind the big waiter does not overtake it (no starvation).
        assert!(budget.try_reserve(4 * UNIT).is_err());
        drop(a);
        assert_eq!(waiter.await.unwrap(), Ok(8 * UNIT));
        assert_eq!(budget.available(), 10 * UNIT);
    }

    #[tokio::test]
    async fn sizes_round_up_to_the_unit() {
        let budget = MemoryBudget::new(3 * UNIT + 5);
        assert_eq!(budget.total(), 3 * UNIT);
        let r = budget.try_reserve(UNIT + 1).unwrap();
        assert_eq!(r.bytes(), 2 * UNIT);
        assert_eq!(budget.available(), UNIT);
    }
}
