//! The unary gRPC API over a real socket: the same core and error map as REST, health
//! that turns SERVING only once the models are warm, and server reflection.

use crate::common;

use pb::inference_client::InferenceClient;
use posebridge::api::grpc::pb;
use tonic::Code;

fn right_arm() -> Vec<pb::Keypoint3> {
    common::pb_right_arm(-0.25)
}

async fn channel(url: String) -> tonic::transport::Channel {
    tonic::transport::Channel::from_shared(url)
        .unwrap()
        .connect()
        .await
        .unwrap()
}

async fn health(url: String, service: &str) -> i32 {
    let mut h = tonic_health::pb::health_client::HealthClient::new(channel(url).await);
    h.check(tonic_health::pb::HealthCheckRequest {
        service: service.to_string(),
    })
    .await
    .unwrap()
    .into_inner()
    .status
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_is_not_serving_until_warm_and_unary_calls_are_unavailable() {
    let server = common::serve_all(common::test_config(), false).await;
    let not_serving = tonic_health::pb::health_check_response::ServingStatus::NotServing as i32;
    let serving = tonic_health::pb::health_check_response::ServingStatus::Serving as i32;
    assert_eq!(health(server.grpc_url(), "").await, not_serving);
    assert_eq!(
        health(server.teleop_url(), "posebridge.v1.Teleop").await,
        not_serving
    );
    let mut client = InferenceClient::connect(server.grpc_url()).await.unwrap();
    let err = client
        .fill_keypoints(pb::FillKeypointsRequest {
            keypoints: right_arm(),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::Unavailable);
    server.engine.warm_up().await.unwrap();
    let mut status = not_serving;
    for _ in 0..100 {
        status = health(server.grpc_url(), "posebridge.v1.Inference").await;
        if status == serving {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    assert_eq!(status, serving);
    assert_eq!(health(server.teleop_url(), "").await, serving);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unary_calls_mirror_rest() {
    let server = common::serve_all(common::test_config(), true).await;
    let mut client = InferenceClient::connect(server.grpc_url()).await.unwrap();

    let robots = client
        .list_robots(pb::ListRobotsRequest {})
        .await
        .unwrap()
        .into_inner();
    let names: Vec<&str> = robots.robots.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(names, ["so101", "ur5e"]);
    let models = client
        .list_models(pb::ListModelsRequest {})
        .await
        .unwrap()
        .into_inner();
    assert!(models.models.iter().any(|m| m.name == "pose_landmark_full"));
    // Backend, tier and element as `/v1/models` reports them, model by model.
    let rest: serde_json::Value = reqwest::get(format!("http://{}/v1/models", server.http))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let rest = rest["models"].as_array().unwrap();
    assert_eq!(rest.len(), models.models.len());
    for (g, r) in models.models.iter().zip(rest) {
        assert_eq!(g.name, r["name"]);
        assert!(!g.backend.is_empty() && !g.precision.is_empty() && !g.element.is_empty());
        assert_eq!(g.backend, r["backend"], "{}", g.name);
        assert_eq!(g.precision, r["precision"], "{}", g.name);
        assert_eq!(g.element, r["element"], "{}", g.name);
        assert_eq!(g.requested_element, r["requested_element"], "{}", g.name);
    }

    // A frame with a robot command, encoded and raw.
    let command = Some(pb::CommandRequest {
        robot: "so101".into(),
        mode: pb::RetargetMode::Cartesian as i32,
        ..Default::default()
    });
    let jpeg = common::fixture("astronaut.jpg");
    let r = client
        .analyze_frame(pb::AnalyzeFrameRequest {
            image: Some(pb::Image {
                data: Some(pb::image::Data::Encoded(jpeg.clone())),
            }),
            command: command.clone(),
            hands: false,
            hand: None,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.people.len(), 1);
    assert_eq!(r.people[0].keypoints.len(), 33);
    assert_eq!(r.command.as_ref().unwrap().positions.len(), 6);
    // The same image as raw RGB gets the same keypoints as REST gives for the JPEG.
    let rgb = image::load_from_memory(&jpeg).unwrap().to_rgb8();
    let raw = client
        .analyze_frame(pb::AnalyzeFrameRequest {
            image: Some(pb::Image {
                data: Some(pb::image::Data::Raw(pb::RawImage {
                    width: rgb.width(),
                    height: rgb.height(),
                    rgb: rgb.as_raw().clone(),
                })),
            }),
            command: None,
            hands: false,
            hand: None,
        })
        .await
        .unwrap()
        .into_inner();
    let rest: serde_json::Value = common::post_fixture(
        &reqwest::Client::new(),
        &common::Server {
            addr: server.http,
            engine: server.engine.clone(),
            metrics: server.metrics.clone(),
        },
        "astronaut.jpg",
    )
    .await
    .json()
    .await
    .unwrap();
    let nose_rest = rest["people"][0]["keypoints"][0]["x"].as_f64().unwrap();
    let nose_raw = raw.people[0].keypoints[0].x as f64;
    assert!(
        (nose_rest - nose_raw).abs() < 2.0,
        "raw {nose_raw} vs REST {nose_rest} (decoders differ slightly)"
    );

    // Hands, on a hand photo.
    let photo = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/hands/nocurl.jpg"
    ))
    .unwrap();
    let r = client
        .analyze_frame(pb::AnalyzeFrameRequest {
            image: Some(pb::Image {
                data: Some(pb::image::Data::Encoded(photo)),
            }),
            command: None,
            hands: true,
            hand: Some(pb::HandCommandRequest {
                robot: "hand12".into(),
                ..Default::default()
            }),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.hands.len(), 1);
    assert_eq!(r.hands[0].command.as_ref().unwrap().positions.len(), 12);
    assert_eq!(r.hands[0].keypoints.len(), 21);
    assert_eq!(r.hands[0].source, "palm_detector");

    // Keypoints → joints and a command.
    let r = client
        .fill_keypoints(pb::FillKeypointsRequest {
            keypoints: right_arm(),
            command: Some(pb::CommandRequest {
                robot: "ur5e".into(),
                ..Default::default()
            }),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.command.unwrap().robot, "ur5e");
    assert!(r.joints.iter().any(|j| j.name == "right_elbow"));
    // A detected joint carries no expected error.
    assert!(r.joints.iter().all(|j| j.expected_error_m.is_none()));

    // An occluded elbow is filled, and the wire carries its expected error (issue 17).
    let mut occluded = right_arm();
    for k in &mut occluded {
        if k.name == "right_elbow" {
            k.visibility = Some(0.1);
        }
    }
    let r = client
        .fill_keypoints(pb::FillKeypointsRequest {
            keypoints: occluded,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let elbow = r.joints.iter().find(|j| j.name == "right_elbow").unwrap();
    assert_eq!(elbow.source, pb::JointSource::IkMlp as i32, "{elbow:?}");
    let e = elbow
        .expected_error_m
        .expect("a filled elbow's expected error");
    assert!(e > 0.0 && e < 1.0, "{e}");
    assert!(r
        .joints
        .iter()
        .filter(|j| j.source == pb::JointSource::Detected as i32)
        .all(|j| j.expected_error_m.is_none()));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn errors_map_to_the_issue_s_codes_with_the_field() {
    let server = common::serve_all(common::test_config(), true).await;
    let mut client = InferenceClient::connect(server.grpc_url()).await.unwrap();
    let field = |s: &tonic::Status| {
        s.metadata()
            .get("posebridge-field")
            .map(|v| v.to_str().unwrap().to_string())
    };
    let mut bad = right_arm();
    bad[4].x = f32::NAN;
    let e = client
        .fill_keypoints(pb::FillKeypointsRequest {
            keypoints: bad,
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert_eq!(field(&e).as_deref(), Some("keypoints[4].x"));

    let e = client
        .fill_keypoints(pb::FillKeypointsRequest {
            keypoints: right_arm(),
            command: Some(pb::CommandRequest {
                robot: "ur6".into(),
                ..Default::default()
            }),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    assert_eq!(field(&e).as_deref(), Some("robot"));

    for (image, want) in [
        (None, "image"),
        (
            Some(pb::image::Data::Encoded(b"GIF89a".to_vec())),
            "image.encoded",
        ),
        (
            Some(pb::image::Data::Raw(pb::RawImage {
                width: 10,
                height: 10,
                rgb: vec![0; 299],
            })),
            "image",
        ),
    ] {
        let e = client
            .analyze_frame(pb::AnalyzeFrameRequest {
                image: image.map(|d| pb::Image { data: Some(d) }),
                command: None,
                hands: false,
                hand: None,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
        assert_eq!(field(&e).as_deref(), Some(want));
    }
    let e = client
        .fill_keypoints(pb::FillKeypointsRequest {
            keypoints: right_arm(),
            command: Some(pb::CommandRequest {
                robot: "ur5e".into(),
                mode: 7,
                ..Default::default()
            }),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(field(&e).as_deref(), Some("command.mode"));
    let text = common::metrics_text(
        &reqwest::Client::new(),
        &common::Server {
            addr: server.http,
            engine: server.engine.clone(),
            metrics: server.metrics.clone(),
        },
    )
    .await;
    assert!(
        text.contains(
            r#"posebridge_grpc_requests_total{code="invalid_argument",method="FillKeypoints"} 2"#
        ),
        "{}",
        text.lines()
            .filter(|l| l.contains("grpc"))
            .collect::<Vec<_>>()
            .join("\n")
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reflection_lists_the_services() {
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    let server = common::serve_all(common::test_config(), true).await;
    for (url, want) in [
        (server.grpc_url(), "posebridge.v1.Inference"),
        (server.teleop_url(), "posebridge.v1.Teleop"),
    ] {
        let mut client = ServerReflectionClient::new(channel(url.clone()).await);
        let request = ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        };
        let mut replies = client
            .server_reflection_info(tokio_stream::iter([request]))
            .await
            .unwrap()
            .into_inner();
        let reply = replies.message().await.unwrap().unwrap();
        let Some(MessageResponse::ListServicesResponse(list)) = reply.message_response else {
            panic!("unexpected reflection reply");
        };
        let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
        assert!(names.iter().any(|n| n == want), "{names:?}");
        assert!(
            names.iter().any(|n| n == "grpc.health.v1.Health"),
            "{names:?}"
        );
        // Only what this port serves: the other port's service is not listed.
        let other = if want.ends_with("Inference") {
            "posebridge.v1.Teleop"
        } else {
            "posebridge.v1.Inference"
        };
        assert!(!names.iter().any(|n| n == other), "{names:?}");
        // v1alpha (grpcio's Python reflection client) lists the same.
        use tonic_reflection::pb::v1alpha::server_reflection_client::ServerReflectionClient as AlphaClient;
        use tonic_reflection::pb::v1alpha::server_reflection_request::MessageRequest as AlphaRequest;
        use tonic_reflection::pb::v1alpha::server_reflection_response::MessageResponse as AlphaResponse;
        let mut alpha = AlphaClient::new(channel(url).await);
        let request = tonic_reflection::pb::v1alpha::ServerReflectionRequest {
            host: String::new(),
            message_request: Some(AlphaRequest::ListServices(String::new())),
        };
        let reply = alpha
            .server_reflection_info(tokio_stream::iter([request]))
            .await
            .unwrap()
            .into_inner()
            .message()
            .await
            .unwrap()
            .unwrap();
        let Some(AlphaResponse::ListServicesResponse(list)) = reply.message_response else {
            panic!("unexpected v1alpha reflection reply");
        };
        let alpha_names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
        assert_eq!(alpha_names, names);
    }
}
