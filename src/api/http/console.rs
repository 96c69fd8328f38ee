//! The operator console at `/console`: a page and its ES modules, embedded in the binary
//! at build time (`include_bytes!` of `console/`), so nothing is fetched at run time and
//! the page always matches the server it came from. The vendored three.js and
//! urdf-loader (`console/vendor/`, refreshed from npm by `make console-vendor`) are served
//! with their licences.
//!
//! The routes are public (`auth::needs`): the page asks for the API key and sends it with
//! every call it makes.

use axum::extract::Path;
use axum::http::{header, HeaderValue};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;

use super::error::ApiError;
use super::AppState;

/// The page.
pub const INDEX: &str = "/console";
/// The page, with the slash a browser may add.
pub const INDEX_SLASH: &str = "/console/";
/// Its scripts, styles and vendored modules.
pub const ASSETS: &str = "/console/{*path}";

/// One embedded file.
struct Asset {
    path: &'static str,
    content_type: &'static str,
    bytes: &'static [u8],
}

macro_rules! asset {
    ($path:literal, $type:expr) => {
        Asset {
            path: $path,
            content_type: $type,
            bytes: include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/console/", $path)),
        }
    };
}

const JS: &str = "text/javascript; charset=utf-8";

/// Every file the page loads. A file not listed here is a 404, never a read from disk.
const ASSETS_TABLE: &[Asset] = &[
    asset!("index.html", "text/html; charset=utf-8"),
    asset!("console.css", "text/css; charset=utf-8"),
    asset!("app.js", JS),
    asset!("api.js", JS),
    asset!("camera.js", JS),
    asset!("overlay.js", JS),
    asset!("panels.js", JS),
    asset!("robot3d.js", JS),
    asset!("vendor/three/three.module.min.js", JS),
    asset!("vendor/three/three.core.min.js", JS),
    asset!("vendor/three/examples/jsm/loaders/STLLoader.js", JS),
    asset!("vendor/three/examples/jsm/loaders/ColladaLoader.js", JS),
    asset!("vendor/three/examples/jsm/loaders/TGALoader.js", JS),
    asset!("vendor/three/examples/jsm/controls/OrbitControls.js", JS),
    asset!("vendor/three/LICENSE", "text/plain; charset=utf-8"),
    asset!("vendor/urdf-loader/src/URDFLoader.js", JS),
    asset!("vendor/urdf-loader/src/URDFClasses.js", JS),
    asset!("vendor/urdf-loader/LICENSE", "text/plain; charset=utf-8"),
];

/// The console's routes (merged into the REST router).
pub fn routes() -> Router<AppState> {
    Router::new()
        .route(INDEX, get(index))
        .route(INDEX_SLASH, get(index))
        .route(ASSETS, get(file))
}

async fn index() -> Result<Response, ApiError> {
    serve("index.html")
}

async fn file(Path(path): Path<String>) -> Result<Response, ApiError> {
    serve(&path)
}

fn serve(path: &str) -> Result<Response, ApiError> {
    let asset = ASSETS_TABLE
        .iter()
        .find(|a| a.path == path)
        .ok_or_else(|| ApiError::NotFound {
            path: format!("{INDEX_SLASH}{path}"),
        })?;
    let mut response = asset.bytes.into_response();
    let headers = response.headers_mut();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static(asset.content_type),
    );
    // The assets change with the binary; revalidating is cheap on loopback and saves an
    // operator from a stale page after an upgrade.
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    Ok(response)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_asset_is_found_and_others_are_not() {
        for a in ASSETS_TABLE {
            assert!(serve(a.path).is_ok(), "{}", a.path);
            assert!(!a.bytes.is_empty(), "{}", a.path);
        }
        assert!(serve("../Cargo.toml").is_err());
        assert!(serve("vendor/three/package.json").is_err());
    }

    /// Every module the page imports by path is one the server embeds.
    #[test]
    fn the_page_imports_only_embedded_files() {
        let index = std::str::from_utf8(ASSETS_TABLE[0].bytes).unwrap();
        for (i, _) in index.match_indices("/console/") {
            let rest = &index[i + "/console/".len()..];
            let end = rest.find(['"', '\'']).unwrap();
            let path = &rest[..end];
            if path.is_empty() || path.ends_with('/') {
                continue;
            }
            assert!(serve(path).is_ok(), "index.html names {path}");
        }
    }
}
