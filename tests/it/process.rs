//! The real `posebridge` binary as a child process: started on port-0 listeners, its
//! addresses read from its JSON log, stopped with a signal.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

pub const BIN: &str = env!("CARGO_BIN_EXE_posebridge");

/// A running server process and its (REST, gRPC, teleop) addresses.
pub struct Process {
    pub child: Child,
    pub http: String,
    pub grpc: String,
    pub teleop: String,
    /// The rest of its log lines, as they come.
    pub log: mpsc::Receiver<String>,
}

impl Process {
    /// `posebridge serve` on loopback port 0 with one worker and `extra` flags, once it
    /// says it is ready (60 s at most).
    pub fn start(extra: &[&str]) -> Self {
        Self::start_with(extra, &[])
    }

    /// [`Process::start`] with environment variables (e.g. `POSEBRIDGE_CONFIG`).
    pub fn start_with(extra: &[&str], env: &[(&str, &std::ffi::OsStr)]) -> Self {
        let mut child = Command::new(BIN)
            .args([
                "serve",
                "--http-addr",
                "127.0.0.1:0",
                "--grpc-addr",
                "127.0.0.1:0",
                "--teleop-addr",
                "127.0.0.1:0",
                "--workers",
                "1",
                "--log-format",
                "json",
            ])
            .args(extra)
            .envs(env.iter().copied())
            .env("RUST_LOG", "info")
            .stderr(Stdio::piped())
            .stdout(Stdio::null())
            .spawn()
            .unwrap();
        let stderr = child.stderr.take().unwrap();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let deadline = Instant::now() + Duration::from_secs(60);
        let (mut addrs, mut ready) = (None, false);
        while !(ready && addrs.is_some()) {
            let line = rx
                .recv_timeout(deadline.saturating_duration_since(Instant::now()))
                .expect("server starts");
            // ONNX Runtime may print its own (non-JSON) lines; only ours are parsed.
            let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) else {
                continue;
            };
            let f = &v["fields"];
            if f["message"] == "listening (REST, gRPC, teleop)" {
                let a = |k: &str| f[k].as_str().unwrap().to_string();
                addrs = Some((a("http"), a("grpc"), a("teleop")));
            }
            ready |= f["message"].as_str().is_some_and(|m| m.contains("ready"));
        }
        let (http, grpc, teleop) = addrs.unwrap();
        Self {
            child,
            http,
            grpc,
            teleop,
            log: rx,
        }
    }

    /// Sends SIGTERM.
    pub fn terminate(&self) {
        let status = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(status.success());
    }

    /// Waits for the exit, at most `limit` (then kills it and fails); the exit status
    /// and how long it took.
    pub fn wait_exit(&mut self, limit: Duration) -> (std::process::ExitStatus, Duration) {
        let started = Instant::now();
        loop {
            if let Some(code) = self.child.try_wait().unwrap() {
                return (code, started.elapsed());
            }
            if started.elapsed() > limit {
                let _ = self.child.kill();
                panic!("the server did not exit within {limit:?}");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        // A failed test must not leave a server behind.
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
