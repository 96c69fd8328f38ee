//! The operator console in a real browser: Debian's headless Chromium, driven by Playwright
//! for Python (`tests/python/console_browser.py`, venv `tools/.venv-console`), with a fake
//! camera playing a video built from the fixture frames. A robot controller holds the
//! robot's teleop stream from this test; the page attaches to its session over the
//! operator WebSocket. Checked: the skeleton is drawn, the controller's commands come from
//! the page's frames and change, the e-stop button and the space bar latch the robot (the
//! controller's stream shows `estop`), resume releases it, and the page shows the
//! disconnected state when the server stops.
//!
//! `make test` installs Chromium (`tools/setup_chromium.sh`, root) and the venv; without
//! root and without Chromium the test says why and skips.

use crate::common;
use crate::teleop_support::*;

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pb::teleop_reply::Msg as Reply;
use pb::teleop_request::Msg;
use posebridge::api::grpc::pb;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader, Lines};
use tokio::process::{Child, ChildStdin, ChildStdout};

const CHROMIUM: &str = "/usr/bin/chromium";

/// The browser driver, one command line in and one JSON line out.
struct Browser {
    child: Child,
    /// The driver's scratch directory (the .y4m, the browser profile).
    work: PathBuf,
    stdin: ChildStdin,
    lines: Lines<BufReader<ChildStdout>>,
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn is_root() -> bool {
    std::fs::read_to_string("/proc/self/status")
        .map(|s| {
            s.lines()
                .any(|l| l.starts_with("Uid:") && l.split_whitespace().nth(1) == Some("0"))
        })
        .unwrap_or(false)
}

/// The venv's python, or `None` (with the reason printed) when the test must skip.
fn prerequisites() -> Option<PathBuf> {
    let python = root().join("tools/.venv-console/bin/python");
    let missing: Vec<String> = [CHROMIUM.into(), python.clone()]
        .iter()
        .filter(|p| !p.exists())
        .map(|p| p.display().to_string())
        .collect();
    if missing.is_empty() {
        return Some(python);
    }
    // As root (the dev container, CI) `make test` installs both: missing is a failure.
    assert!(
        !is_root(),
        "{missing:?} missing: run `make console-test-deps` (make test does)"
    );
    eprintln!(
        "SKIPPED console browser test: {missing:?} missing and not root to install them \
         (tools/setup_chromium.sh needs apt-get as root; make console-venv)"
    );
    None
}

impl Browser {
    async fn launch(python: &Path, url: &str, work: &Path) -> Self {
        let mut child = tokio::process::Command::new(python)
            .arg(root().join("tests/python/console_browser.py"))
            .args(["--url", url, "--chromium", CHROMIUM])
            .arg("--frames")
            .arg(common::fixtures())
            .arg("--work")
            .arg(work)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .kill_on_drop(true)
            .spawn()
            .unwrap();
        let stdin = child.stdin.take().unwrap();
        let lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let mut b = Browser {
            child,
            work: work.to_path_buf(),
            stdin,
            lines,
        };
        b.read().await;
        b
    }

    async fn read(&mut self) -> serde_json::Value {
        let line = tokio::time::timeout(Duration::from_secs(90), self.lines.next_line())
            .await
            .expect("the browser driver answers within 90 s")
            .unwrap()
            .expect("the browser driver exited (its stderr is above)");
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(v["ok"], true, "browser: {v:#}");
        v
    }

    async fn quit(mut self) {
        let _ = self.stdin.write_all(b"quit\n").await;
        let _ = self.stdin.flush().await;
        let _ = tokio::time::timeout(Duration::from_secs(20), self.child.wait()).await;
        let _ = std::fs::remove_dir_all(&self.work);
    }

    /// Runs one driver command; the answer's `d` is the page's dataset.
    async fn cmd(&mut self, line: &str) -> serde_json::Value {
        self.stdin
            .write_all(format!("{line}\n").as_bytes())
            .await
            .unwrap();
        self.stdin.flush().await.unwrap();
        self.read().await
    }
}

/// What the controller's stream has shown.
#[derive(Default)]
struct Seen {
    commands: Vec<pb::JointCommand>,
    events: Vec<pb::SessionEvent>,
}

/// A robot controller holding `robot_id`'s stream: it reports a measured state that follows
/// the commands exactly (a perfect robot), every 20 ms, and records what it receives.
struct Controller {
    seen: Arc<Mutex<Seen>>,
    _task: tokio::task::JoinHandle<()>,
}

impl Controller {
    async fn attach(server: &common::FullServer, robot: &str, robot_id: &str) -> Self {
        let mut first = patient(config(robot));
        if let Some(Msg::Config(c)) = &mut first.msg {
            c.robot_id = robot_id.into();
        }
        let mut s = open(server, first).await.unwrap();
        let Reply::Started(_) = s.next().await else {
            panic!("SessionStarted first")
        };
        let seen = Arc::new(Mutex::new(Seen::default()));
        let record = seen.clone();
        let home = at_home(robot);
        let task = tokio::spawn(async move {
            let mut state = home;
            let mut tick = tokio::time::interval(Duration::from_millis(20));
            loop {
                tokio::select! {
                    m = s.rx.message() => match m {
                        Ok(Some(pb::TeleopReply { msg: Some(Reply::Command(c)) })) => {
                            state.positions = c.positions.clone();
                            state.velocities = c.velocities.clone();
                            record.lock().unwrap().commands.push(c);
                        }
                        Ok(Some(pb::TeleopReply { msg: Some(Reply::Event(e)) })) => {
                            record.lock().unwrap().events.push(e);
                        }
                        Ok(Some(_)) => {}
                        Ok(None) | Err(_) => return,
                    },
                    _ = tick.tick() => {
                        let m = pb::TeleopRequest { msg: Some(Msg::State(state.clone())) };
                        if s.tx.send(m).await.is_err() {
                            return;
                        }
                    }
                }
            }
        });
        Controller { seen, _task: task }
    }

    /// Waits (20 s) until `what` holds of everything seen so far.
    async fn until(&self, why: &str, what: impl Fn(&Seen) -> bool) {
        let t = Instant::now();
        while !what(&self.seen.lock().unwrap()) {
            assert!(
                t.elapsed() < Duration::from_secs(20),
                "controller: {why}; last statuses {:?}",
                self.last_statuses()
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    fn last_statuses(&self) -> Vec<Vec<String>> {
        let seen = self.seen.lock().unwrap();
        let n = seen.commands.len();
        seen.commands[n.saturating_sub(5)..]
            .iter()
            .map(|c| c.status.clone())
            .collect()
    }

    fn estop_events(&self) -> usize {
        estops(&self.seen.lock().unwrap())
    }

    fn count(&self) -> usize {
        self.seen.lock().unwrap().commands.len()
    }
}

fn estops(s: &Seen) -> usize {
    s.events
        .iter()
        .filter(|e| e.kind == pb::session_event::Kind::Estop as i32)
        .count()
}

/// A command for one of the page's frames: their capture times are the browser's clock in
/// µs since the epoch, far above anything the controller sent.
fn from_page(c: &pb::JointCommand) -> bool {
    c.capture_time_us > 1_000_000_000_000_000
}

/// The real server and the browser driver pointed at it, or `None` when the test skips.
async fn setup(name: &str) -> Option<(common::FullServer, Browser)> {
    let python = prerequisites()?;
    let server = common::serve_all(common::test_config(), true).await;
    let work = std::env::temp_dir().join(format!("posebridge-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&work).unwrap();
    let b = Browser::launch(&python, &format!("http://{}", server.http), &work).await;
    Some((server, b))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_console_drives_the_robot_and_its_estop_latches_it() {
    let Some((server, mut b)) = setup("console").await else {
        return;
    };
    let controller = Controller::attach(&server, "so101", "console-1").await;
    b.cmd("goto robot_id=console-1&robot=so101&fps=15&autostart=1")
        .await;

    // The skeleton is drawn from the server's results, and the page's frames drive the
    // controller's robot: its commands echo the page's capture times and move.
    let d = b
        .cmd("wait Number(d.keypointsDrawn) >= 20 && d.command !== undefined")
        .await;
    assert!(
        d["d"]["keypointsDrawn"]
            .as_str()
            .unwrap()
            .parse::<u32>()
            .unwrap()
            >= 20
    );
    controller
        .until("commands for the page's frames that change", |s| {
            let page: Vec<&pb::JointCommand> = s.commands.iter().filter(|c| from_page(c)).collect();
            page.len() >= 5 && page.windows(2).any(|w| w[0].positions != w[1].positions)
        })
        .await;
    if let Some(dir) = std::env::var_os("CONSOLE_SCREENSHOTS") {
        b.cmd("wait Number(d.results) >= 5").await;
        let path = Path::new(&dir).join("console.png");
        b.cmd(&format!("shot {}", path.display())).await;
    }

    // The button latches the robot's stop: the page says so, the controller's stream too.
    for (how, release) in [
        ("click estop", "click resume"),
        ("key Space", "click resume"),
    ] {
        let before = controller.count();
        let stops = controller.estop_events();
        b.cmd(how).await;
        b.cmd("wait d.state === 'estopped'").await;
        controller
            .until(&format!("estop after `{how}`"), |s| {
                s.commands[before..].iter().any(|c| has(c, "estop")) && estops(s) > stops
            })
            .await;
        let resumed = controller.count();
        b.cmd(release).await;
        b.cmd("wait d.state !== 'estopped'").await;
        controller
            .until("commands without estop after resume", |s| {
                s.commands[resumed..].iter().any(|c| !has(c, "estop"))
            })
            .await;
    }

    // The server stops: the page shows it.
    server.shutdown.cancel();
    let _ = tokio::time::timeout(Duration::from_secs(10), server.done).await;
    // The server says why (`shutting_down`) before it closes: an error state either way.
    b.cmd("wait d.state === 'error' || d.state === 'disconnected'")
        .await;
    b.quit().await;
}

/// Standalone preview, no robot session: the page posts its frames to `POST /v1/frames`
/// and draws the skeleton and the hands it gets back; the 3D view has the robot's URDF.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_console_previews_against_the_stateless_api() {
    let Some((_server, mut b)) = setup("preview").await else {
        return;
    };
    b.cmd("goto mode=preview&robot=so101&fps=15&autostart=1")
        .await;
    let d = b
        .cmd("wait Number(d.keypointsDrawn) >= 20 && d.command !== undefined && d.robotJoints === '6'")
        .await;
    assert_eq!(d["d"]["state"], "preview", "{d:#}");
    assert_eq!(
        d["d"]["robot3d"], "so101",
        "the 3D view loaded the URDF: {d:#}"
    );
    if let Some(dir) = std::env::var_os("CONSOLE_SCREENSHOTS") {
        let path = Path::new(&dir).join("console-preview.png");
        b.cmd(&format!("shot {}", path.display())).await;
    }
    b.quit().await;
}

/// Capture-to-command latency as the page measures it (its clock at capture to the result
/// carrying that `capture_us`), at 15 and 30 fps, side by side in one run. A measurement,
/// not a check: `make bench-console` (docs/performance.md).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "a measurement: make bench-console"]
async fn latency() {
    let Some((server, mut b)) = setup("latency").await else {
        return;
    };
    let _controller = Controller::attach(&server, "so101", "console-1").await;
    let seconds = std::env::var("CONSOLE_SECONDS").unwrap_or_else(|_| "20".into());
    println!("fps | frames sent/s | results/s | capture→command median ms | p95 | p99 | server median ms | n");
    for fps in [15, 30] {
        b.cmd(&format!(
            "goto robot_id=console-1&robot=so101&fps={fps}&autostart=1"
        ))
        .await;
        b.cmd("wait Number(d.results) >= 10").await;
        let s = b.cmd(&format!("stats {seconds}")).await;
        let f = |k: &str| s[k].as_f64().unwrap();
        println!(
            "{fps} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {}",
            f("sent_per_s"),
            f("per_s"),
            f("median"),
            f("p95"),
            f("p99"),
            f("server_median"),
            s["n"]
        );
    }
    b.quit().await;
}
