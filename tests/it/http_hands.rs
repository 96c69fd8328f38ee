//! Hands over a real socket, against MediaPipe Hands (0.10.14, `mp.solutions.hands`,
//! static mode) on real photos (tests/fixtures/hands: the npm package fingerpose's assets,
//! MIT). Target: mean landmark error ≤ 1.5 % of the hand's size.

use crate::common;

use serde_json::Value;

fn hand_size(points: &[(f64, f64)]) -> f64 {
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for &(x, y) in points {
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x);
        y1 = y1.max(y);
    }
    (x1 - x0).hypot(y1 - y0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hands_match_mediapipe_on_real_photos() {
    let server = common::serve(common::test_config(), true).await;
    let client = reqwest::Client::new();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/hands");
    let expected: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("expected.json")).unwrap()).unwrap();
    let mut worst: f64 = 0.0;
    for (name, e) in expected["images"].as_object().unwrap() {
        let (w, h) = (e["width"].as_f64().unwrap(), e["height"].as_f64().unwrap());
        let r: Value = client
            .post(server.url("/v1/frames?hands=true"))
            .header("content-type", "image/jpeg")
            .body(std::fs::read(dir.join(name)).unwrap())
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let got = r["hands"].as_array().unwrap();
        let want = e["hands"].as_array().unwrap();
        assert_eq!(got.len(), want.len(), "{name}: hands found");
        for eh in want {
            let pts: Vec<(f64, f64)> = eh["landmarks"]
                .as_array()
                .unwrap()
                .iter()
                .map(|p| (p[0].as_f64().unwrap() * w, p[1].as_f64().unwrap() * h))
                .collect();
            // The nearest hand by mean distance.
            let (err, hand) = got
                .iter()
                .map(|g| {
                    let k = g["keypoints"].as_array().unwrap();
                    let d: f64 = k
                        .iter()
                        .zip(&pts)
                        .map(|(k, p)| {
                            (k["x"].as_f64().unwrap() - p.0).hypot(k["y"].as_f64().unwrap() - p.1)
                        })
                        .sum::<f64>()
                        / pts.len() as f64;
                    (d, g)
                })
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .unwrap();
            let pct = err / hand_size(&pts) * 100.0;
            println!("{name}: mean error {err:.3} px = {pct:.4} % of the hand");
            worst = worst.max(pct);
            assert_eq!(hand["handedness"], eh["handedness"], "{name}: handedness");
            assert_eq!(hand["source"], "palm_detector", "no body in these photos");
            assert_eq!(hand["keypoints"].as_array().unwrap().len(), 21);
            assert_eq!(hand["world_keypoints"].as_array().unwrap().len(), 21);
        }
    }
    assert!(worst <= 1.5, "worst mean error {worst} % of the hand");
    // Without ?hands=true there are none.
    let r: Value = client
        .post(server.url("/v1/frames"))
        .header("content-type", "image/jpeg")
        .body(std::fs::read(dir.join("nocurl.jpg")).unwrap())
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert!(r.get("hands").is_none());
}

/// The body-derived ROI (MediaPipe Holistic's placement from the wrist, pinky and index)
/// skips the palm detector. No photo here shows a body and hands that MediaPipe finds
/// (it finds none on the astronaut), so the wrist, pinky and index come from MediaPipe's
/// own hand landmarks (wrist, pinky MCP, index MCP), where BlazePose puts its hand points.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_roi_from_the_body_s_hand_points_finds_the_same_hand() {
    use posebridge::hands::detector::pose_to_roi;
    let server = common::serve(common::test_config(), true).await;
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/hands");
    let expected: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("expected.json")).unwrap()).unwrap();
    let mut worst: f64 = 0.0;
    for (name, e) in expected["images"].as_object().unwrap() {
        let bytes = std::fs::read(dir.join(name)).unwrap();
        let image = posebridge::vision::image::decode(
            &bytes,
            posebridge::vision::image::FrameFormat::Jpeg,
            1 << 24,
        )
        .unwrap();
        let lm = &e["hands"][0]["landmarks"];
        let xy = |i: usize| {
            [
                lm[i][0].as_f64().unwrap() as f32,
                lm[i][1].as_f64().unwrap() as f32,
            ]
        };
        let roi = pose_to_roi(xy(0), xy(17), xy(5), image.width, image.height);
        let (w, h) = (image.width as f64, image.height as f64);
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        let found = server
            .engine
            .hands_from_body(std::sync::Arc::new(image), vec![roi], deadline)
            .await
            .unwrap();
        assert_eq!(
            found.len(),
            1,
            "{name}: the hand is found in the body-derived ROI"
        );
        let pts: Vec<(f64, f64)> = (0..21)
            .map(|i| {
                (
                    lm[i][0].as_f64().unwrap() * w,
                    lm[i][1].as_f64().unwrap() * h,
                )
            })
            .collect();
        let err: f64 = found[0]
            .landmarks
            .iter()
            .zip(&pts)
            .map(|(p, q)| (p[0] as f64 * w - q.0).hypot(p[1] as f64 * h - q.1))
            .sum::<f64>()
            / 21.0;
        let pct = err / hand_size(&pts) * 100.0;
        println!("{name}: body-derived ROI, mean error {pct:.3} % of the hand");
        worst = worst.max(pct);
    }
    // Holistic refines this ROI with a recrop model the 0.10.14 wheel does not ship; one
    // landmark-to-ROI step instead leaves 3–5 % on these close-up photos (docs/hands.md).
    assert!(worst <= 6.0, "worst mean error {worst} % of the hand");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_hand_follows_the_operator_s_hand_through_the_governor() {
    let server = common::serve(common::test_config(), true).await;
    let client = reqwest::Client::new();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/hands");
    let robots: Value = common::get_json(&client, &server, "/v1/robots").await;
    let hand = &robots["hands"][0];
    assert_eq!(hand["name"], "hand12");
    assert_eq!(hand["joints"].as_array().unwrap().len(), 12);
    let limits: Vec<(f64, f64, f64)> = hand["joints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| {
            (
                j["lower"].as_f64().unwrap(),
                j["upper"].as_f64().unwrap(),
                j["velocity"].as_f64().unwrap(),
            )
        })
        .collect();
    let home = [0.1, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0.3, 0.1, 0.1];
    for (photo, mode) in [("nocurl.jpg", "vector"), ("fullcurl.jpg", "direct")] {
        // The person's right hand (MediaPipe's label on an unmirrored photo: `Left`, as in
        // nocurl) or left (fullcurl, labelled `Right`).
        let side = if photo == "nocurl.jpg" {
            "right"
        } else {
            "left"
        };
        let form = reqwest::multipart::Form::new()
            .part(
                "image",
                reqwest::multipart::Part::bytes(std::fs::read(dir.join(photo)).unwrap())
                    .mime_str("image/jpeg")
                    .unwrap(),
            )
            .text(
                "hand_previous",
                serde_json::json!({"positions": home, "timestamp": 1.0}).to_string(),
            );
        let r: Value = client
            .post(server.url(&format!(
                "/v1/frames?hand_robot=hand12&hand_mode={mode}&hand_side={side}&timestamp=1.033"
            )))
            .multipart(form)
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let cmd = &r["hands"][0]["command"];
        assert_eq!(cmd["robot"], "hand12", "{photo}: {r}");
        let q = cmd["positions"].as_array().unwrap();
        let v = cmd["velocities"].as_array().unwrap();
        assert!(
            v.iter().any(|v| v.as_f64().unwrap() != 0.0),
            "{photo}: it moves: {cmd}"
        );
        for ((q, v), (lo, hi, vmax)) in q.iter().zip(v).zip(&limits) {
            let (q, v) = (q.as_f64().unwrap(), v.as_f64().unwrap());
            assert!(q >= *lo && q <= *hi && v.abs() <= *vmax, "{photo}: {cmd}");
        }
    }
    // An unknown hand is 404; a bad previous part names its field.
    let r = client
        .post(server.url("/v1/frames?hand_robot=hand13"))
        .header("content-type", "image/jpeg")
        .body(std::fs::read(dir.join("nocurl.jpg")).unwrap())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), reqwest::StatusCode::NOT_FOUND);
    let form = reqwest::multipart::Form::new()
        .part(
            "image",
            reqwest::multipart::Part::bytes(std::fs::read(dir.join("nocurl.jpg")).unwrap())
                .mime_str("image/jpeg")
                .unwrap(),
        )
        .text("hand_previous", r#"{"positions": [1e400], "timestamp": 1}"#);
    let r = client
        .post(server.url("/v1/frames?hand_robot=hand12"))
        .multipart(form)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), reqwest::StatusCode::UNPROCESSABLE_ENTITY);
}
