//! The request half of the corpus: JSON for `/v1/keypoints`, multipart for `/v1/frames`,
//! raw protobuf for the unary gRPC methods, and paths and methods that do not exist.

use bytes::{Buf, BufMut};
use serde_json::json;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::{Code, Status};

use super::images::cut;
use super::Body;
use crate::common;

fn body(
    name: &'static str,
    ext: &'static str,
    (method, route): (&'static str, &'static str),
    content_type: &'static str,
    bytes: Vec<u8>,
    status: u16,
    kind: Option<&'static str>,
) -> Body {
    Body {
        name,
        method,
        ext,
        route,
        content_type,
        bytes,
        status,
        kind,
    }
}

const KEYPOINTS: (&str, &str) = ("POST", "/v1/keypoints");
const FRAMES: (&str, &str) = ("POST", "/v1/frames");
const FRAMES_UR5E: (&str, &str) = ("POST", "/v1/frames?robot=ur5e");
const JSON: &str = "application/json";
const BOUNDARY: &str = "multipart/form-data; boundary=XyZ";

fn torso() -> Vec<serde_json::Value> {
    vec![
        json!({"name": "left_shoulder", "x": 0.2, "y": -0.5, "z": 0.0, "visibility": 0.99}),
        json!({"name": "right_shoulder", "x": -0.2, "y": -0.5, "z": 0.0, "visibility": 0.99}),
        json!({"name": "left_hip", "x": 0.1, "y": 0.0, "z": 0.0, "visibility": 0.99}),
        json!({"name": "right_hip", "x": -0.1, "y": 0.0, "z": 0.0, "visibility": 0.99}),
    ]
}

fn with_previous(previous: serde_json::Value) -> Vec<u8> {
    json!({"keypoints": torso(), "robot": "ur5e", "timestamp": 1.1, "previous": previous})
        .to_string()
        .into_bytes()
}

const HOME6: [f64; 6] = [0.0, -1.5, 1.5, 0.0, 0.0, 0.0];

/// One multipart body from (name, content type, filename, data) parts.
fn multipart(parts: &[(&str, &str, &str, &[u8])], closed: bool) -> Vec<u8> {
    let mut out = Vec::new();
    for (name, ct, filename, data) in parts {
        out.extend_from_slice(b"--XyZ\r\n");
        let disposition = if filename.is_empty() {
            format!("Content-Disposition: form-data; name=\"{name}\"\r\n")
        } else {
            format!("Content-Disposition: form-data; name=\"{name}\"; filename=\"{filename}\"\r\n")
        };
        out.extend_from_slice(disposition.as_bytes());
        if !ct.is_empty() {
            out.extend_from_slice(format!("Content-Type: {ct}\r\n").as_bytes());
        }
        out.extend_from_slice(b"\r\n");
        out.extend_from_slice(data);
        out.extend_from_slice(b"\r\n");
    }
    if closed {
        out.extend_from_slice(b"--XyZ--\r\n");
    }
    out
}

/// A protobuf length-delimited field (`field` < 16).
fn pb_len(field: u8, data: &[u8]) -> Vec<u8> {
    let mut out = vec![(field << 3) | 2];
    let mut n = data.len();
    loop {
        let byte = (n & 0x7F) as u8;
        n >>= 7;
        if n == 0 {
            out.push(byte);
            break;
        }
        out.push(byte | 0x80);
    }
    out.extend_from_slice(data);
    out
}

const ANALYZE: &str = "grpc:/posebridge.v1.Inference/AnalyzeFrame";
const FILL: &str = "grpc:/posebridge.v1.Inference/FillKeypoints";

pub(super) fn cases() -> Vec<Body> {
    let jpg = common::fixture("astronaut.jpg");
    let good = json!({"keypoints": torso()}).to_string();
    let bad_json = Some("malformed_json");
    let invalid = Some("invalid_input");
    let mut v = vec![
        // JSON: exactly one object.
        body(
            "json_trailing_garbage",
            "json",
            KEYPOINTS,
            JSON,
            format!("{good}xyz").into_bytes(),
            400,
            bad_json,
        ),
        body(
            "json_two_objects",
            "json",
            KEYPOINTS,
            JSON,
            format!("{good}{good}").into_bytes(),
            400,
            bad_json,
        ),
        body(
            "json_top_level_array",
            "json",
            KEYPOINTS,
            JSON,
            json!([torso()]).to_string().into_bytes(),
            422,
            invalid,
        ),
        body(
            "json_top_level_string",
            "json",
            KEYPOINTS,
            JSON,
            b"\"keypoints\"".to_vec(),
            422,
            invalid,
        ),
        body(
            "json_top_level_null",
            "json",
            KEYPOINTS,
            JSON,
            b"null".to_vec(),
            422,
            invalid,
        ),
        body(
            "json_empty_body",
            "json",
            KEYPOINTS,
            JSON,
            Vec::new(),
            400,
            bad_json,
        ),
        body(
            "json_whitespace_only",
            "json",
            KEYPOINTS,
            JSON,
            b"  \n ".to_vec(),
            400,
            bad_json,
        ),
        body(
            "json_cut_short",
            "json",
            KEYPOINTS,
            JSON,
            good.as_bytes()[..good.len() / 2].to_vec(),
            400,
            bad_json,
        ),
        body(
            "json_nan_literal",
            "json",
            KEYPOINTS,
            JSON,
            good.replace("0.99", "NaN").into_bytes(),
            400,
            bad_json,
        ),
        body(
            "json_invalid_utf8",
            "json",
            KEYPOINTS,
            JSON,
            [&good.as_bytes()[..20], b"\xFF\xFE", &good.as_bytes()[20..]].concat(),
            400,
            bad_json,
        ),
        body(
            "json_nested_10000_deep",
            "json",
            KEYPOINTS,
            JSON,
            format!(
                "{{\"keypoints\": {}{}}}",
                "[".repeat(10_000),
                "]".repeat(10_000)
            )
            .into_bytes(),
            422,
            invalid,
        ),
        body(
            "json_wrong_type",
            "json",
            KEYPOINTS,
            JSON,
            good.replacen("0.2", "\"0.2\"", 1).into_bytes(),
            422,
            invalid,
        ),
        body(
            "json_wrong_content_type",
            "json",
            KEYPOINTS,
            "text/plain",
            good.clone().into_bytes(),
            415,
            Some("unsupported_media_type"),
        ),
    ];
    // An unknown 1 MB name: refused, and not echoed back whole.
    let mut long = torso();
    long.push(json!({"name": "x".repeat(1 << 20), "x": 0.0, "y": 0.0, "z": 0.0}));
    v.push(body(
        "json_unknown_name_1mb",
        "json",
        KEYPOINTS,
        JSON,
        json!({"keypoints": long}).to_string().into_bytes(),
        422,
        invalid,
    ));
    // The previous command: counts, lengths and limits, never repaired silently.
    let kp = |n: usize| -> Vec<serde_json::Value> {
        (0..n)
            .map(|_| json!({"name": "left_wrist", "x": 0.3, "y": 0.0, "z": 0.0}))
            .collect()
    };
    v.extend([
        body("json_previous_keypoints_34", "json", KEYPOINTS, JSON, with_previous(json!({"positions": HOME6, "timestamp": 1.0, "keypoints": kp(34)})), 422, invalid),
        body("json_previous_keypoints_5000", "json", KEYPOINTS, JSON, with_previous(json!({"positions": HOME6, "timestamp": 1.0, "keypoints": kp(5000)})), 422, invalid),
        body("json_previous_velocities_short", "json", KEYPOINTS, JSON, with_previous(json!({"positions": HOME6, "velocities": [0.0, 0.0], "timestamp": 1.0})), 422, invalid),
        body("json_previous_velocities_1e6", "json", KEYPOINTS, JSON, with_previous(json!({"positions": HOME6, "velocities": [0.0, 1e6, 0.0, 0.0, 0.0, 0.0], "timestamp": 1.0})), 422, invalid),
        body("json_previous_positions_short", "json", KEYPOINTS, JSON, with_previous(json!({"positions": [0.0, 0.0, 0.0], "timestamp": 1.0})), 422, invalid),
        body("json_previous_position_past_limit", "json", KEYPOINTS, JSON, with_previous(json!({"positions": [0.0, -1.5, 1.5, 0.0, 0.0, 100.0], "timestamp": 1.0})), 422, invalid),
        body("json_previous_is_array", "json", KEYPOINTS, JSON, with_previous(json!([1, 2, 3])), 422, invalid),
    ]);
    // Multipart.
    let img = |data: &'static [u8]| ("image", "image/jpeg", "", data);
    let jpg_static: &'static [u8] = Box::leak(jpg.clone().into_boxed_slice());
    let half: &'static [u8] = Box::leak(cut(&jpg, 50).into_boxed_slice());
    let prev = |p: serde_json::Value| -> &'static [u8] {
        Box::leak(p.to_string().into_bytes().into_boxed_slice())
    };
    let ok_prev = json!({"positions": HOME6, "timestamp": 1.0});
    v.extend([
        body("multipart_one_image", "bin", FRAMES, BOUNDARY, multipart(&[img(jpg_static)], true), 200, None),
        body("multipart_two_images", "bin", FRAMES, BOUNDARY, multipart(&[img(jpg_static), img(half)], true), 400, Some("duplicate_part")),
        body("multipart_no_image", "bin", FRAMES, BOUNDARY, multipart(&[("other", "text/plain", "", b"hi")], true), 400, Some("missing_image_part")),
        body("multipart_truncated_jpeg", "bin", FRAMES, BOUNDARY, multipart(&[img(half)], true), 422, Some("truncated_image")),
        body("multipart_image_as_text", "bin", FRAMES, BOUNDARY, multipart(&[("image", "text/plain", "", jpg_static)], true), 415, Some("unsupported_media_type")),
        body("multipart_unterminated", "bin", FRAMES, BOUNDARY, multipart(&[img(jpg_static)], false), 400, Some("malformed_multipart")),
        body("multipart_no_boundary", "bin", FRAMES, "multipart/form-data", multipart(&[img(jpg_static)], true), 400, Some("malformed_multipart")),
        body("multipart_garbage", "bin", FRAMES, BOUNDARY, b"this is not a multipart body".to_vec(), 400, None),
        body("multipart_previous_trailing", "bin", FRAMES_UR5E, BOUNDARY, multipart(&[img(jpg_static), ("previous", JSON, "", Box::leak(format!("{ok_prev}x").into_bytes().into_boxed_slice()))], true), 400, bad_json),
        body("multipart_previous_array", "bin", FRAMES_UR5E, BOUNDARY, multipart(&[img(jpg_static), ("previous", JSON, "", prev(json!([1])))], true), 422, invalid),
        body("multipart_two_previous", "bin", FRAMES_UR5E, BOUNDARY, multipart(&[("previous", JSON, "", prev(ok_prev.clone())), ("previous", JSON, "", prev(ok_prev.clone())), img(jpg_static)], true), 400, Some("duplicate_part")),
        body("multipart_previous_velocities_1e6", "bin", FRAMES_UR5E, BOUNDARY, multipart(&[img(jpg_static), ("previous", JSON, "", prev(json!({"positions": HOME6, "velocities": [1e6, 0, 0, 0, 0, 0], "timestamp": 1.0})))], true), 422, invalid),
    ]);
    // Paths and methods.
    v.extend([
        body(
            "get_unknown_path",
            "bin",
            ("GET", "/v1/nope"),
            "",
            Vec::new(),
            404,
            Some("not_found"),
        ),
        body(
            "post_unknown_path",
            "bin",
            ("POST", "/v2/frames"),
            "image/jpeg",
            jpg.clone(),
            404,
            Some("not_found"),
        ),
        body(
            "get_frames",
            "bin",
            ("GET", "/v1/frames"),
            "",
            Vec::new(),
            405,
            Some("method_not_allowed"),
        ),
        body(
            "post_healthz",
            "bin",
            ("POST", "/healthz"),
            JSON,
            b"{}".to_vec(),
            405,
            Some("method_not_allowed"),
        ),
    ]);
    // Raw protobuf to the unary gRPC methods (status = the gRPC code).
    let invalid_argument = Code::InvalidArgument as u16;
    v.extend([
        body(
            "pb_wire_type_7",
            "pb",
            ("POST", ANALYZE),
            "",
            vec![0x0F, 0xFF, 0xFF, 0xFF],
            invalid_argument,
            None,
        ),
        body(
            "pb_truncated_varint",
            "pb",
            ("POST", ANALYZE),
            "",
            vec![0x0A, 0xFF],
            invalid_argument,
            None,
        ),
        body(
            "pb_length_past_end",
            "pb",
            ("POST", ANALYZE),
            "",
            vec![0x0A, 0x10, 0x01],
            invalid_argument,
            None,
        ),
        body(
            "pb_field_1_as_varint",
            "pb",
            ("POST", ANALYZE),
            "",
            vec![0x08, 0x01],
            invalid_argument,
            None,
        ),
        body(
            "pb_empty_request",
            "pb",
            ("POST", ANALYZE),
            "",
            Vec::new(),
            invalid_argument,
            None,
        ),
        body(
            "pb_image_garbage",
            "pb",
            ("POST", ANALYZE),
            "",
            pb_len(1, &pb_len(1, b"junk")),
            invalid_argument,
            Some("invalid_input"),
        ),
        body(
            "pb_image_truncated_jpeg",
            "pb",
            ("POST", ANALYZE),
            "",
            pb_len(1, &pb_len(1, &cut(&jpg, 60))),
            invalid_argument,
            Some("truncated_image"),
        ),
        body(
            "pb_fill_garbage",
            "pb",
            ("POST", FILL),
            "",
            vec![0xFF; 64],
            invalid_argument,
            None,
        ),
    ]);
    v
}

/// A codec that sends and receives raw bytes, to put any message on the wire.
#[derive(Clone, Copy, Default)]
pub(super) struct Raw;

impl Codec for Raw {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = Raw;
    type Decoder = Raw;
    fn encoder(&mut self) -> Raw {
        Raw
    }
    fn decoder(&mut self) -> Raw {
        Raw
    }
}

impl Encoder for Raw {
    type Item = Vec<u8>;
    type Error = Status;
    fn encode(&mut self, item: Vec<u8>, dst: &mut EncodeBuf<'_>) -> Result<(), Status> {
        dst.put_slice(&item);
        Ok(())
    }
}

impl Decoder for Raw {
    type Item = Vec<u8>;
    type Error = Status;
    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, Status> {
        let mut out = vec![0; src.remaining()];
        src.copy_to_slice(&mut out);
        Ok(Some(out))
    }
}

/// Sends `message` as-is to `path` and returns the status (OK included).
pub(super) async fn grpc_raw(url: String, path: &str, message: Vec<u8>) -> Status {
    let channel = tonic::transport::Endpoint::new(url)
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut grpc = tonic::client::Grpc::new(channel);
    grpc.ready().await.unwrap();
    let path = tonic::codegen::http::uri::PathAndQuery::try_from(path.to_string()).unwrap();
    match grpc.unary(tonic::Request::new(message), path, Raw).await {
        Ok(_) => Status::ok(""),
        Err(s) => s,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grpc_wire_errors_have_the_right_codes_and_are_counted() {
    let server = common::serve_all(common::test_config(), true).await;
    let path = "/posebridge.v1.Inference/AnalyzeFrame";
    let garbage = grpc_raw(server.grpc_url(), path, vec![0x0F, 0xFF]).await;
    assert_eq!(garbage.code(), Code::InvalidArgument, "{garbage:?}");
    // One byte over the 16 MiB default limit.
    let limit = common::test_config().server.max_body_bytes;
    let big = grpc_raw(server.grpc_url(), path, vec![0; limit + 1]).await;
    assert_eq!(big.code(), Code::ResourceExhausted, "{big:?}");
    let text = reqwest::get(format!("http://{}/metrics", server.http))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    for code in ["invalid_argument", "resource_exhausted"] {
        let line =
            format!("posebridge_grpc_requests_total{{code=\"{code}\",method=\"AnalyzeFrame\"}} 1");
        assert!(
            text.contains(&line),
            "{line} not in\n{}",
            text.lines()
                .filter(|l| l.contains("grpc_requests"))
                .collect::<Vec<_>>()
                .join("\n")
        );
    }
}
