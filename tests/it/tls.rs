//! TLS on the real listeners with certificates made here (rcgen): a handshake on each
//! port, plain text refused, mutual TLS with and without a client certificate (and a
//! certificate standing for a key), and a certificate reload without a restart.

use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

use posebridge::api::grpc::pb;
use posebridge::api::grpc::pb::inference_client::InferenceClient;
use posebridge::api::grpc::pb::teleop_client::TeleopClient;
use posebridge::auth::keys::KeyRecord;
use posebridge::auth::Scope;
use rcgen::{BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, KeyPair};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Identity};

use crate::auth::{keys_file, with_token, TempDir};
use crate::common;

/// A CA and what it signs.
pub struct Ca {
    pub pem: String,
    cert: rcgen::Certificate,
    key: KeyPair,
}

impl Ca {
    pub fn new(name: &str) -> Self {
        let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params.distinguished_name.push(DnType::CommonName, name);
        let key = KeyPair::generate().unwrap();
        let cert = params.self_signed(&key).unwrap();
        Ca {
            pem: cert.pem(),
            cert,
            key,
        }
    }

    /// (certificate PEM, key PEM) for `cn`, a server (localhost, 127.0.0.1) or a client.
    pub fn issue(&self, cn: &str, server: bool) -> (String, String) {
        let names = if server {
            vec!["localhost".to_string(), "127.0.0.1".to_string()]
        } else {
            Vec::new()
        };
        let mut params = CertificateParams::new(names).unwrap();
        params.distinguished_name.push(DnType::CommonName, cn);
        params.extended_key_usages = vec![if server {
            ExtendedKeyUsagePurpose::ServerAuth
        } else {
            ExtendedKeyUsagePurpose::ClientAuth
        }];
        let key = KeyPair::generate().unwrap();
        let cert = params.signed_by(&key, &self.cert, &self.key).unwrap();
        (cert.pem(), key.serialize_pem())
    }
}

/// Writes a server certificate from `ca` to dir/server.{crt,key} (atomically, as
/// cert-manager's symlink swap is).
pub fn write_server_cert(dir: &Path, ca: &Ca) {
    let (cert, key) = ca.issue("posebridge", true);
    for (name, text) in [("server.crt", cert), ("server.key", key)] {
        let tmp = dir.join(format!("{name}.tmp"));
        std::fs::write(&tmp, text).unwrap();
        std::fs::rename(&tmp, dir.join(name)).unwrap();
    }
}

fn tls_config(dir: &Path, client_ca: Option<&Path>) -> posebridge::config::Config {
    let mut config = common::test_config();
    config.tls.cert_file = Some(dir.join("server.crt"));
    config.tls.key_file = Some(dir.join("server.key"));
    config.tls.client_ca_file = client_ca.map(Path::to_path_buf);
    config.tls.reload_interval_ms = 100;
    config
}

/// A REST client trusting `ca`, resolving `localhost` to the server.
pub fn https(ca: &Ca, addr: SocketAddr, identity: Option<(&str, &str)>) -> reqwest::Client {
    let mut b = reqwest::Client::builder()
        .use_rustls_tls()
        .tls_built_in_root_certs(false)
        .add_root_certificate(reqwest::Certificate::from_pem(ca.pem.as_bytes()).unwrap())
        .resolve("localhost", addr);
    if let Some((cert, key)) = identity {
        b = b.identity(reqwest::Identity::from_pem(format!("{cert}{key}").as_bytes()).unwrap());
    }
    b.build().unwrap()
}

/// A gRPC channel over TLS trusting `ca`.
pub async fn grpc_tls(
    ca: &Ca,
    addr: SocketAddr,
    identity: Option<(&str, &str)>,
) -> Result<Channel, tonic::transport::Error> {
    let mut tls = ClientTlsConfig::new()
        .ca_certificate(Certificate::from_pem(&ca.pem))
        .domain_name("localhost");
    if let Some((cert, key)) = identity {
        tls = tls.identity(Identity::from_pem(cert, key));
    }
    Channel::from_shared(format!("https://127.0.0.1:{}", addr.port()))
        .unwrap()
        .tls_config(tls)?
        .connect()
        .await
}

async fn health(channel: Channel) -> Result<i32, tonic::Status> {
    let mut client = tonic_health::pb::health_client::HealthClient::new(channel);
    Ok(client
        .check(tonic_health::pb::HealthCheckRequest {
            service: String::new(),
        })
        .await?
        .into_inner()
        .status)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_port_speaks_tls_and_refuses_plain_text() {
    let dir = TempDir::new("tls");
    let ca = Ca::new("test CA");
    write_server_cert(&dir.0, &ca);
    let server = common::serve_all(tls_config(&dir.0, None), true).await;

    let client = https(&ca, server.http, None);
    let url = format!("https://localhost:{}/healthz", server.http.port());
    let r = client.get(&url).send().await.unwrap();
    assert_eq!(r.status(), 200);
    // (This reqwest build offers only HTTP/1.1 in ALPN; gRPC below negotiates h2.)
    assert_eq!(r.version(), reqwest::Version::HTTP_11);
    // Plain HTTP to the TLS port gets no answer.
    let plain = reqwest::Client::new()
        .get(format!("http://{}/healthz", server.http))
        .timeout(Duration::from_secs(5))
        .send()
        .await;
    assert!(plain.is_err(), "{plain:?}");

    for port in [server.grpc, server.teleop] {
        let channel = grpc_tls(&ca, port, None).await.unwrap();
        assert_eq!(health(channel).await.unwrap(), 1, "SERVING on {port}");
        // A plain-text client cannot talk to it.
        let plain = async {
            let channel = Channel::from_shared(format!("http://{port}"))
                .unwrap()
                .connect()
                .await
                .map_err(|e| tonic::Status::unavailable(e.to_string()))?;
            health(channel).await
        };
        let plain = tokio::time::timeout(Duration::from_secs(10), plain)
            .await
            .expect("the refusal is prompt");
        assert!(plain.is_err(), "{port}: {plain:?}");
    }
    let mut inference = InferenceClient::new(grpc_tls(&ca, server.grpc, None).await.unwrap());
    let robots = inference
        .list_robots(pb::ListRobotsRequest {})
        .await
        .unwrap();
    assert_eq!(robots.into_inner().robots.len(), 2);
    // A client trusting another CA refuses the server.
    let other = Ca::new("other CA");
    assert!(https(&other, server.http, None)
        .get(&url)
        .send()
        .await
        .is_err());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutual_tls_needs_a_client_certificate_which_can_stand_for_a_key() {
    let dir = TempDir::new("mtls");
    let ca = Ca::new("test CA");
    write_server_cert(&dir.0, &ca);
    let client_ca = Ca::new("robots CA");
    std::fs::write(dir.0.join("clients.pem"), &client_ca.pem).unwrap();
    let keys = dir.0.join("keys.toml");
    let tokens = keys_file(
        &keys,
        &[
            (
                "robot-7",
                &[Scope::Teleop(Some("so101".into()))],
                |r: &mut KeyRecord| r.cert_cn = Some("robot-7.example".into()),
            ),
            ("operator", &[Scope::Infer], |_: &mut KeyRecord| {}),
        ],
    );
    let mut config = tls_config(&dir.0, Some(&dir.0.join("clients.pem")));
    config.auth.keys_file = Some(keys);
    config.teleop.allow_home_start = true;
    let server = common::serve_all(config, true).await;
    let (cert, key) = client_ca.issue("robot-7.example", false);
    let identity = Some((cert.as_str(), key.as_str()));
    let url = format!("https://localhost:{}/v1/robots", server.http.port());

    // Without a client certificate: no handshake, on every port.
    assert!(https(&ca, server.http, None)
        .get(&url)
        .send()
        .await
        .is_err());
    for port in [server.grpc, server.teleop] {
        let r = async {
            health(
                grpc_tls(&ca, port, None)
                    .await
                    .map_err(|e| tonic::Status::unavailable(e.to_string()))?,
            )
            .await
        };
        assert!(r.await.is_err(), "{port}");
    }
    // A certificate from another CA is refused too.
    let (rogue_cert, rogue_key) = Ca::new("rogue").issue("robot-7.example", false);
    let rogue = https(&ca, server.http, Some((&rogue_cert, &rogue_key)));
    assert!(rogue.get(&url).send().await.is_err());

    // With the certificate: the connection works, and the certificate is the key robot-7.
    let client = https(&ca, server.http, identity);
    let r = client.get(&url).send().await.unwrap();
    assert_eq!(r.status(), 403, "robot-7 has no `infer`");
    let r = client
        .get(&url)
        .bearer_auth(&tokens["operator"])
        .send()
        .await
        .unwrap();
    assert_eq!(
        r.status(),
        200,
        "a token takes precedence over the certificate"
    );

    let channel = grpc_tls(&ca, server.teleop, identity).await.unwrap();
    let open = |robot: &'static str| {
        let mut client = TeleopClient::new(channel.clone());
        async move {
            let (tx, rx) = mpsc::channel(4);
            tx.send(pb::TeleopRequest {
                msg: Some(pb::teleop_request::Msg::Config(pb::SessionConfig {
                    robot: robot.into(),
                    client_id: "mtls".into(),
                    ..Default::default()
                })),
            })
            .await
            .unwrap();
            let mut replies = client
                .stream(with_token(ReceiverStream::new(rx), None))
                .await?
                .into_inner();
            let first = replies.message().await?;
            Ok::<_, tonic::Status>((first, tx))
        }
    };
    let (first, _keep) = open("so101").await.unwrap();
    assert!(matches!(
        first.and_then(|f| f.msg),
        Some(pb::teleop_reply::Msg::Started(_))
    ));
    let e = open("ur5e").await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::PermissionDenied);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn certificates_reload_without_a_restart() {
    let dir = TempDir::new("reload");
    let first = Ca::new("first CA");
    write_server_cert(&dir.0, &first);
    let server = common::serve_all(tls_config(&dir.0, None), false).await;
    let url = format!("https://localhost:{}/healthz", server.http.port());
    assert_eq!(
        https(&first, server.http, None)
            .get(&url)
            .send()
            .await
            .unwrap()
            .status(),
        200
    );
    // Rotate: a certificate from a new CA, written in place.
    let second = Ca::new("second CA");
    write_server_cert(&dir.0, &second);
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    loop {
        // New clients (no pooled connection) see the new certificate.
        let r = https(&second, server.http, None).get(&url).send().await;
        if r.is_ok() {
            break;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "not reloaded: {r:?}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(https(&first, server.http, None)
        .get(&url)
        .send()
        .await
        .is_err());
    let channel = grpc_tls(&second, server.grpc, None).await.unwrap();
    health(channel).await.unwrap();
    // A broken file keeps the working certificate.
    std::fs::write(dir.0.join("server.crt"), "not a certificate").unwrap();
    tokio::time::sleep(Duration::from_millis(400)).await;
    assert_eq!(
        https(&second, server.http, None)
            .get(&url)
            .send()
            .await
            .unwrap()
            .status(),
        200
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_grpcio_client_connects_over_tls_with_a_token() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = root.join("tools/.venv-grpc/bin/python");
    assert!(
        python.exists(),
        "{}: run `make grpc-venv`",
        python.display()
    );
    let dir = TempDir::new("pytls");
    let ca = Ca::new("test CA");
    write_server_cert(&dir.0, &ca);
    std::fs::write(dir.0.join("ca.pem"), &ca.pem).unwrap();
    let keys = dir.0.join("keys.toml");
    let tokens = keys_file(
        &keys,
        &[(
            "py",
            &[Scope::Infer, Scope::Teleop(Some("so101".into()))],
            |_: &mut KeyRecord| {},
        )],
    );
    let mut config = tls_config(&dir.0, None);
    config.auth.keys_file = Some(keys);
    let server = common::serve_all(config, true).await;
    let run = |token: Option<&str>| {
        let mut c = tokio::process::Command::new(&python);
        c.arg(root.join("tests/python/grpc_client.py"))
            .args(["--grpc", &server.grpc.to_string()])
            .args(["--teleop", &server.teleop.to_string()])
            .arg("--frame")
            .arg(common::fixtures().join("astronaut.jpg"))
            .arg("--ca")
            .arg(dir.0.join("ca.pem"));
        if let Some(t) = token {
            c.args(["--token", t]);
        }
        c.output()
    };
    let out = run(Some(&tokens["py"])).await.unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "python client failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(
        summary["stream"]["inputs"],
        serde_json::json!([1, 2, 3, 4, 5])
    );
    // Without the token the first call is refused.
    let out = run(None).await.unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("UNAUTHENTICATED"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
