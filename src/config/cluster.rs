//! `[cluster]`'s peer addresses: with several replicas, `StopAll` must reach every one of
//! them, so a cluster without a way to reach its peers is a configuration error, not a
//! StopAll that silently stops one replica's robots.

use super::{check, Config, ConfigError};

impl Config {
    /// With `replicas > 1`: `peer_url` (a template naming `{ordinal}`) or `peers` (one per
    /// replica), not both; `http://` or `https://` addresses, `https://` with a CA; the
    /// timeout in range.
    pub(super) fn validate_peers(&self) -> Result<(), ConfigError> {
        let c = &self.cluster;
        check(
            (1..=10_000).contains(&c.peer_timeout_ms),
            "cluster.peer_timeout_ms",
            c.peer_timeout_ms,
            "must be 1..=10000",
        )?;
        check(
            c.peer_url.is_none() || c.peers.is_empty(),
            "cluster.peers",
            c.peers.len(),
            "set cluster.peer_url or cluster.peers, not both",
        )?;
        if let Some(t) = &c.peer_url {
            check(
                t.contains("{ordinal}"),
                "cluster.peer_url",
                t,
                "must contain {ordinal} (each replica's address differs)",
            )?;
        }
        if c.replicas > 1 {
            check(
                c.peer_url.is_some() || !c.peers.is_empty(),
                "cluster.peer_url",
                "unset",
                "required with cluster.replicas > 1 (StopAll must reach every replica); or set cluster.peers",
            )?;
        }
        check(
            c.peers.is_empty() || c.peers.len() == c.replicas as usize,
            "cluster.peers",
            c.peers.len(),
            "must list one address per replica (cluster.replicas), by ordinal",
        )?;
        for ordinal in 0..c.replicas {
            let Some(url) = c.peer(ordinal) else { continue };
            let tls = url.starts_with("https://");
            check(
                tls || url.starts_with("http://"),
                if c.peers.is_empty() {
                    "cluster.peer_url"
                } else {
                    "cluster.peers"
                },
                &url,
                "must be an http:// or https:// address",
            )?;
            check(
                !tls || c.peer_ca_file.is_some(),
                "cluster.peer_ca_file",
                "unset",
                "required for https:// peers (it verifies their certificates)",
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use crate::config::Config;

    fn err(c: &Config) -> String {
        c.validate().unwrap_err().to_string()
    }

    #[test]
    fn several_replicas_need_their_peers() {
        let mut c = Config::default();
        c.cluster.replicas = 2;
        assert!(err(&c).starts_with("cluster.peer_url"), "{}", err(&c));
        c.cluster.peer_url = Some("http://teleop:50051".into());
        assert!(err(&c).contains("{ordinal}"), "{}", err(&c));
        c.cluster.peer_url = Some("https://teleop-{ordinal}:50051".into());
        assert!(err(&c).starts_with("cluster.peer_ca_file"), "{}", err(&c));
        c.cluster.peer_url = Some("teleop-{ordinal}:50051".into());
        assert!(err(&c).contains("http://"), "{}", err(&c));
        c.cluster.peer_url = Some("http://teleop-{ordinal}:50051".into());
        c.validate().unwrap();
        c.cluster.peers = vec!["http://a:1".into()];
        assert!(err(&c).contains("not both"), "{}", err(&c));
        c.cluster.peer_url = None;
        assert!(err(&c).contains("one address per replica"), "{}", err(&c));
        c.cluster.peers.push("http://b:2".into());
        c.validate().unwrap();
        c.cluster.peer_timeout_ms = 0;
        assert!(
            err(&c).starts_with("cluster.peer_timeout_ms"),
            "{}",
            err(&c)
        );
    }

    #[test]
    fn one_replica_needs_no_peers() {
        Config::default().validate().unwrap();
    }
}
