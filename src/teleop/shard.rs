//! Which replica of a StatefulSet owns a robot. A robot's session (its latch, tracking and
//! filter state, its one controller) lives in one process, so every replica must agree on
//! the owner of every `robot_id` without talking to the others, and must agree with the
//! router in front of them (deploy/k8s/router): the owner is the peer nginx's plain
//! `hash $key;` picks when all peers are up with equal weight (docs/scaling.md).
//!
//! nginx's `ngx_http_upstream_get_hash_peer` (src/http/modules/ngx_http_upstream_hash_module.c,
//! the same in 1.22 and 1.29) computes, on its first try, `w = ((crc32(key) >> 16) & 0x7fff)
//! % total_weight` with the IEEE CRC-32 of `ngx_crc32.h`, and walks the peers in
//! configuration order subtracting each weight: with weight 1 each, the peer index is
//! `((crc32(key) >> 16) & 0x7fff) % n`. Not `crc32(key) % n`: only 15 bits of the CRC are used
//! (Cache::Memcached's hash, which nginx keeps for compatibility).

/// This replica's place in the cluster: its ordinal among `replicas`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    /// This replica's ordinal, `0..replicas` (the StatefulSet pod index).
    pub ordinal: u32,
    /// How many replicas share the robots.
    pub replicas: u32,
}

/// A robot another replica owns.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("robot_id {robot_id:?} belongs to replica {owner} of {replicas}, not to this one ({ordinal}); connect through the router, or to replica {owner}")]
pub struct NotOwner {
    pub robot_id: String,
    /// The replica that owns it.
    pub owner: u32,
    /// This replica.
    pub ordinal: u32,
    pub replicas: u32,
}

impl Default for Shard {
    /// One replica owning every robot.
    fn default() -> Self {
        Self {
            ordinal: 0,
            replicas: 1,
        }
    }
}

impl Shard {
    /// The replica that owns `robot_id`: the peer nginx's `hash $key;` picks among
    /// `replicas` equal peers.
    ///
    /// ```
    /// use posebridge::teleop::shard::Shard;
    /// let s = Shard { ordinal: 0, replicas: 2 };
    /// // crc32("ur5e") = 0xb53964ed (IEEE); (0xb539 & 0x7fff) % 2 = 1.
    /// assert_eq!(s.owner("ur5e"), 1);
    /// // crc32("arm-0") = 0xe5baf3c7: 0xe5baf3c7 % 2 = 1, but nginx picks (0x65ba % 2) = 0.
    /// assert_eq!(s.owner("arm-0"), 0);
    /// assert_eq!(Shard::default().owner("anything"), 0);
    /// ```
    pub fn owner(&self, robot_id: &str) -> u32 {
        let hash = (crc32(robot_id.as_bytes()) >> 16) & 0x7fff;
        // `replicas` is validated to be at least 1; max(1) keeps a hand-built zero harmless.
        hash % self.replicas.max(1)
    }

    /// Refuses a robot another replica owns, naming it.
    pub fn check(&self, robot_id: &str) -> Result<(), NotOwner> {
        let owner = self.owner(robot_id);
        if owner == self.ordinal {
            Ok(())
        } else {
            Err(NotOwner {
                robot_id: robot_id.to_string(),
                owner,
                ordinal: self.ordinal,
                replicas: self.replicas,
            })
        }
    }
}

/// The IEEE CRC-32 (reflected, polynomial 0xEDB88320, initial and final XOR 0xFFFFFFFF),
/// as `ngx_crc32_long`. Bitwise: robot ids are at most 64 bytes and hashed once per
/// session or request.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xffff_ffffu32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            let mask = (crc & 1).wrapping_neg();
            crc = (crc >> 1) ^ (0xedb8_8320 & mask);
        }
    }
    !crc
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_is_the_ieee_one() {
        // The standard check value, and zlib's CRC of a known string.
        assert_eq!(crc32(b"123456789"), 0xcbf4_3926);
        assert_eq!(crc32(b""), 0);
        assert_eq!(
            crc32(b"The quick brown fox jumps over the lazy dog"),
            0x414f_a339
        );
    }

    #[test]
    fn the_owner_uses_fifteen_bits_of_the_crc_like_nginx() {
        // crc32("123456789") = 0xcbf43926: nginx uses (0xcbf4 & 0x7fff) = 0x4bf4 = 19444.
        let id = "123456789";
        for n in 1..=7u32 {
            assert_eq!(
                Shard {
                    ordinal: 0,
                    replicas: n
                }
                .owner(id),
                19444 % n
            );
        }
        // Where the two formulas differ, the 15-bit one is used: 0xcbf43926 % 3 = 2,
        // 19444 % 3 = 1.
        assert_eq!(0xcbf4_3926u32 % 3, 2);
        assert_eq!(
            Shard {
                ordinal: 0,
                replicas: 3
            }
            .owner(id),
            1
        );
    }

    #[test]
    fn every_robot_has_exactly_one_owner_and_others_are_refused_by_name() {
        let replicas = 3;
        for i in 0..200 {
            let id = format!("arm-{i}");
            let owners: Vec<u32> = (0..replicas)
                .filter(|&k| {
                    Shard {
                        ordinal: k,
                        replicas,
                    }
                    .check(&id)
                    .is_ok()
                })
                .collect();
            assert_eq!(owners.len(), 1, "{id}");
            let other = (owners[0] + 1) % replicas;
            let e = Shard {
                ordinal: other,
                replicas,
            }
            .check(&id)
            .unwrap_err();
            assert_eq!(e.owner, owners[0]);
            assert!(
                e.to_string().contains(&format!("replica {}", owners[0])),
                "{e}"
            );
        }
    }
}
