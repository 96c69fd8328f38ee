//! The robots this server drives, keyed by `robot_id` (the physical robot), not by
//! connection: each entry has its stop latch, what a session keeps between connections
//! (`M`: tracking and filter state), and which session controls it. One controller per
//! robot: a claim while another session holds it is refused, or, when asked and allowed,
//! displaces the holder (which is told, and ends) and waits for it to let go.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, SystemTime};

use tokio::sync::OwnedMutexGuard;
use tokio_util::sync::CancellationToken;

use super::error::{rfc3339, TeleopError};
use super::latch::{Latch, StopKind};
use super::operator::Desk;
use super::shard::Shard;
use crate::metrics::Metrics;

/// Who controls a robot.
#[derive(Clone, Debug)]
struct Holder {
    claim: u64,
    client_id: String,
    session_id: String,
    since: SystemTime,
    /// Cancelled when another session takes the robot over.
    displaced: CancellationToken,
}

/// One robot.
struct Entry<M> {
    latch: Arc<Latch>,
    /// Its operator station slot and session tap.
    desk: Arc<Desk>,
    holder: Mutex<Option<Holder>>,
    /// Locked by the holding session for as long as it runs.
    kept: Arc<tokio::sync::Mutex<M>>,
    /// Who displaced the last holder, for its TAKEN_OVER event.
    displaced_by: Mutex<Option<String>>,
    /// Whether a controller ever claimed it (what it keeps is then a robot's).
    claimed: std::sync::atomic::AtomicBool,
}

impl<M> Entry<M> {
    /// Whether nothing would be lost with it: never claimed, not latched, and nobody holds
    /// it, its desk (an operator, a session) or its latch (an e-stop about to be set).
    /// Called under the registry's lock, where every handle to an entry is made.
    fn spent(self: &Arc<Self>) -> bool {
        !self.claimed.load(Ordering::Acquire)
            && self.latch.get().is_none()
            && Arc::strong_count(self) == 1
            && Arc::strong_count(&self.desk) == 1
            // The entry's and the desk's own.
            && Arc::strong_count(&self.latch) == 2
    }
}

/// Every robot with (or that had) a session.
pub struct Registry<M> {
    robots: Mutex<HashMap<String, Arc<Entry<M>>>>,
    next_claim: AtomicU64,
    max_robots: usize,
    allow_takeover: bool,
    /// How long a takeover waits for the displaced session to let go.
    release_wait: Duration,
    metrics: Option<Arc<Metrics>>,
    /// Which robots are this replica's: a claim for another replica's robot is refused,
    /// so two replicas never drive one robot.
    shard: Shard,
}

/// A request to control a robot.
#[derive(Clone, Debug)]
pub struct ClaimRequest<'a> {
    pub robot_id: &'a str,
    pub client_id: &'a str,
    pub session_id: &'a str,
    pub take_over: bool,
}

/// Control of one robot, for as long as it lives.
pub struct Claim<M> {
    robot_id: String,
    claim: u64,
    entry: Arc<Entry<M>>,
    /// What the robot's previous sessions kept; the session may change it.
    pub kept: OwnedMutexGuard<M>,
    /// Cancelled when another session takes over.
    pub displaced: CancellationToken,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic elsewhere must not wedge every robot: the data stays consistent (plain
    // assignments), so recover it.
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl<M: Default + Send + 'static> Registry<M> {
    /// An empty registry.
    pub fn new(max_robots: usize, allow_takeover: bool, release_wait: Duration) -> Self {
        Self {
            robots: Mutex::new(HashMap::new()),
            next_claim: AtomicU64::new(1),
            max_robots,
            allow_takeover,
            release_wait,
            metrics: None,
            shard: Shard::default(),
        }
    }

    /// Counts operator attaches and detaches in `metrics`.
    pub fn with_metrics(mut self, metrics: Arc<Metrics>) -> Self {
        self.metrics = Some(metrics);
        self
    }

    /// The entry of `robot_id`, made if new (within `max_robots`).
    fn entry(&self, robot_id: &str) -> Result<Arc<Entry<M>>, TeleopError> {
        let mut robots = lock(&self.robots);
        if !robots.contains_key(robot_id) && robots.len() >= self.max_robots {
            // Ids an operator attached to and left without a controller ever coming (a
            // typo, or a client inventing ids) must not lock real robots out.
            robots.retain(|_, e| !e.spent());
        }
        if !robots.contains_key(robot_id) && robots.len() >= self.max_robots {
            return Err(TeleopError::TooManyRobots {
                limit: self.max_robots,
            });
        }
        Ok(robots
            .entry(robot_id.to_string())
            .or_insert_with(|| {
                let latch = Arc::<Latch>::default();
                Arc::new(Entry {
                    desk: Arc::new(Desk::new(
                        robot_id,
                        latch.clone(),
                        self.allow_takeover,
                        self.metrics.clone(),
                    )),
                    latch,
                    holder: Mutex::new(None),
                    kept: Arc::default(),
                    displaced_by: Mutex::new(None),
                    claimed: Default::default(),
                })
            })
            .clone())
    }

    /// The operator station slot of `robot_id` (an operator may attach before any
    /// controller does, so the robot's entry is made if new).
    pub fn desk(&self, robot_id: &str) -> Result<Arc<Desk>, TeleopError> {
        // Another replica's robot: refused before it gets an entry, as for a claim.
        self.shard.check(robot_id)?;
        Ok(self.entry(robot_id)?.desk.clone())
    }

    /// The operator station slot of `robot_id` if the robot is known (never makes an
    /// entry: a request that needs a controller must not fill the registry with ids).
    pub fn existing_desk(&self, robot_id: &str) -> Result<Option<Arc<Desk>>, TeleopError> {
        self.shard.check(robot_id)?;
        Ok(lock(&self.robots).get(robot_id).map(|e| e.desk.clone()))
    }

    /// The registry of replica `shard.ordinal` of `shard.replicas`: it claims only the
    /// robots that replica owns.
    pub fn with_shard(self, shard: Shard) -> Self {
        Self { shard, ..self }
    }

    /// Takes control of `r.robot_id`: refused with [`TeleopError::Held`] while another
    /// session holds it, unless `take_over` is asked and allowed.
    pub async fn claim(&self, r: &ClaimRequest<'_>) -> Result<Claim<M>, TeleopError> {
        // Before the robot gets an entry: another replica's robot leaves no trace here.
        self.shard.check(r.robot_id)?;
        let claim = self.next_claim.fetch_add(1, Ordering::Relaxed);
        let displaced = CancellationToken::new();
        let entry = {
            let entry = self.entry(r.robot_id)?;
            let mut holder = lock(&entry.holder);
            if let Some(h) = holder.as_ref() {
                if !(r.take_over && self.allow_takeover) {
                    return Err(TeleopError::Held {
                        robot_id: r.robot_id.to_string(),
                        holder: h.client_id.clone(),
                        session_id: h.session_id.clone(),
                        since: rfc3339(h.since),
                        hint: if !self.allow_takeover {
                            " (this server does not allow taking over)"
                        } else {
                            " (set take_over to take it over)"
                        },
                    });
                }
                *lock(&entry.displaced_by) = Some(r.client_id.to_string());
                h.displaced.cancel();
            }
            *holder = Some(Holder {
                claim,
                client_id: r.client_id.to_string(),
                session_id: r.session_id.to_string(),
                since: SystemTime::now(),
                displaced: displaced.clone(),
            });
            drop(holder);
            entry.claimed.store(true, Ordering::Release);
            entry
        };
        let kept =
            match tokio::time::timeout(self.release_wait, entry.kept.clone().lock_owned()).await {
                Ok(kept) => kept,
                Err(_) => {
                    release(&entry, claim);
                    return Err(TeleopError::Busy {
                        robot_id: r.robot_id.to_string(),
                        waited_ms: self.release_wait.as_millis() as u64,
                    });
                }
            };
        Ok(Claim {
            robot_id: r.robot_id.to_string(),
            claim,
            entry,
            kept,
            displaced,
        })
    }

    /// Latches every robot's stop; returns their ids, sorted.
    pub fn stop_all(&self, reason: &str, by: Option<&str>) -> Vec<String> {
        let robots = lock(&self.robots);
        let mut ids: Vec<String> = robots
            .iter()
            .map(|(id, e)| {
                e.latch.set_by(StopKind::EStop, reason, by);
                id.clone()
            })
            .collect();
        ids.sort();
        ids
    }

    /// A robot's latch, if the robot is known.
    pub fn latch(&self, robot_id: &str) -> Option<Arc<Latch>> {
        lock(&self.robots).get(robot_id).map(|e| e.latch.clone())
    }
}

fn release<M>(entry: &Entry<M>, claim: u64) {
    let mut holder = lock(&entry.holder);
    if holder.as_ref().is_some_and(|h| h.claim == claim) {
        *holder = None;
    }
}

impl<M> Claim<M> {
    /// The robot's stop latch.
    pub fn latch(&self) -> Arc<Latch> {
        self.entry.latch.clone()
    }

    /// The robot's operator station slot.
    pub fn desk(&self) -> Arc<Desk> {
        self.entry.desk.clone()
    }

    pub fn robot_id(&self) -> &str {
        &self.robot_id
    }

    /// Who took the robot over, once `displaced` is cancelled.
    pub fn displaced_by(&self) -> String {
        lock(&self.entry.displaced_by).clone().unwrap_or_default()
    }

    /// [`Claim::displaced_by`] as a function that outlives borrowing the claim.
    pub fn displaced_by_reader(&self) -> Box<dyn Fn() -> String + Send>
    where
        M: Send + 'static,
    {
        let entry = self.entry.clone();
        Box::new(move || lock(&entry.displaced_by).clone().unwrap_or_default())
    }
}

impl<M> Drop for Claim<M> {
    fn drop(&mut self) {
        release(&self.entry, self.claim);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req<'a>(client_id: &'a str, take_over: bool) -> ClaimRequest<'a> {
        ClaimRequest {
            robot_id: "ur5e",
            client_id,
            session_id: "s",
            take_over,
        }
    }

    #[tokio::test]
    async fn one_holder_per_robot_and_the_refusal_names_it() {
        let r: Registry<u32> = Registry::new(4, false, Duration::from_millis(50));
        let mut a = r.claim(&req("alice", false)).await.unwrap();
        *a.kept = 7;
        let e = r.claim(&req("bob", true)).await.err().unwrap();
        let msg = e.to_string();
        assert!(
            msg.contains("robot ur5e is held by client \"alice\""),
            "{msg}"
        );
        assert!(msg.contains("does not allow"), "{msg}");
        drop(a);
        let b = r.claim(&req("bob", false)).await.unwrap();
        assert_eq!(*b.kept, 7, "what the robot's last session kept");
    }

    #[tokio::test]
    async fn ids_left_by_operators_alone_make_room_but_latched_or_claimed_ones_stay() {
        let r: Registry<u32> = Registry::new(3, false, Duration::from_millis(50));
        // A real robot, claimed once and released: what it kept must survive.
        let mut a = r.claim(&req("alice", false)).await.unwrap();
        *a.kept = 7;
        drop(a);
        // An operator e-stopped a robot before its controller came: the latch must stay.
        let early = r.desk("early").unwrap();
        r.latch("early").unwrap().set(StopKind::EStop, "operator");
        drop(early);
        // An id an operator attached to and left.
        drop(r.desk("typo").unwrap());
        // Full, but the typo makes room.
        let held = r.desk("new").unwrap();
        assert!(r.latch("typo").is_none());
        assert!(r.latch("early").unwrap().get().is_some());
        // Full again, and nothing is spent: the new id's desk is held.
        let e = r.desk("another").err().unwrap();
        assert!(matches!(e, TeleopError::TooManyRobots { limit: 3 }), "{e}");
        drop(held);
        assert!(r.desk("another").is_ok());
        let b = r.claim(&req("bob", false)).await.unwrap();
        assert_eq!(*b.kept, 7, "the claimed robot's entry was never evicted");
    }

    #[tokio::test]
    async fn a_takeover_displaces_the_holder_and_waits_for_it() {
        let r: Arc<Registry<u32>> = Arc::new(Registry::new(4, true, Duration::from_secs(5)));
        let a = r.claim(&req("alice", false)).await.unwrap();
        let displaced = a.displaced.clone();
        let holder = tokio::spawn(async move {
            displaced.cancelled().await;
            let by = a.displaced_by();
            drop(a);
            by
        });
        let b = r.claim(&req("bob", true)).await.unwrap();
        assert_eq!(holder.await.unwrap(), "bob");
        assert!(!b.displaced.is_cancelled());
        // Alice's late release does not free Bob's hold.
        let e = r.claim(&req("carol", false)).await.err().unwrap();
        assert!(e.to_string().contains("\"bob\""), "{e}");
    }

    #[tokio::test]
    async fn stop_all_latches_every_robot_and_the_latch_outlives_sessions() {
        let r: Registry<()> = Registry::new(2, false, Duration::from_millis(50));
        drop(r.claim(&req("a", false)).await.unwrap());
        let other = ClaimRequest {
            robot_id: "so101",
            ..req("b", false)
        };
        let b = r.claim(&other).await.unwrap();
        assert_eq!(r.stop_all("fire", None), ["so101", "ur5e"]);
        assert_eq!(b.latch().get().unwrap().reason, "fire");
        drop(b);
        assert!(r.latch("ur5e").unwrap().get().is_some());
        let third = ClaimRequest {
            robot_id: "x",
            ..req("c", false)
        };
        assert!(matches!(
            r.claim(&third).await,
            Err(TeleopError::TooManyRobots { limit: 2 })
        ));
    }

    #[tokio::test]
    async fn a_replica_claims_only_its_own_robots_and_keeps_no_entry_for_others() {
        // "ur5e" belongs to replica 1 of 2 (shard.rs).
        let mine: Registry<()> =
            Registry::new(1, false, Duration::from_millis(50)).with_shard(Shard {
                ordinal: 1,
                replicas: 2,
            });
        let theirs: Registry<()> =
            Registry::new(1, false, Duration::from_millis(50)).with_shard(Shard {
                ordinal: 0,
                replicas: 2,
            });
        match theirs.claim(&req("a", false)).await {
            Err(TeleopError::NotOwner(e)) => {
                assert_eq!((e.owner, e.ordinal, e.replicas), (1, 0, 2));
            }
            other => panic!("expected NotOwner, got {:?}", other.err()),
        }
        assert!(theirs.latch("ur5e").is_none(), "no entry was made");
        assert!(mine.claim(&req("a", false)).await.is_ok());
    }
}
