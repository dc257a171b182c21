//! The control endpoints: mark an operating point, stop and start the recording.
//!
//! Off unless `[http.control]` is enabled (then 403 with the reason); when on, a request
//! without `Authorization: Bearer TOKEN`, or with another token, is refused with 401 before
//! anything reaches the core. Bodies are limited to [`BODY_LIMIT`] bytes, a mark's text to
//! [`MAX_MARK_CHARS`] characters.

use std::time::Duration;

use axum::extract::{DefaultBodyLimit, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::post;
use axum::{Json, Router};

use super::AppState;
use crate::control::{Command, Refused};

/// Largest request body of a control endpoint (bytes).
pub const BODY_LIMIT: usize = 4096;
/// Longest text of a mark (characters).
pub const MAX_MARK_CHARS: usize = 200;
/// How long a request waits for the core thread's answer.
const ANSWER_LIMIT: Duration = Duration::from_secs(2);

pub(super) fn routes() -> Router<AppState> {
    Router::new()
        .route("/api/v1/control/mark", post(mark))
        .route("/api/v1/control/recording/stop", post(stop_recording))
        .route("/api/v1/control/recording/start", post(start_recording))
        .layer(DefaultBodyLimit::max(BODY_LIMIT))
}

#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct MarkBody {
    /// What the operator wants to remember about this point ("oil 90 C, 2000 rpm, point 7").
    #[serde(default)]
    text: String,
}

fn error(status: StatusCode, message: impl Into<String>) -> Response {
    (status, Json(serde_json::json!({ "error": message.into() }))).into_response()
}

/// The request's bearer token checked against the configured one; `Err` is the response.
fn authorize(s: &AppState, headers: &HeaderMap) -> Result<(), Response> {
    let Some((token, _)) = &s.shared.control else {
        return Err(error(
            StatusCode::FORBIDDEN,
            "control is off (http.control.enabled = false)",
        ));
    };
    let offered = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "));
    match offered {
        Some(t) if token.matches(t.trim()) => Ok(()),
        _ => {
            tracing::warn!("control request refused: missing or wrong token");
            let mut r = error(
                StatusCode::UNAUTHORIZED,
                "a control request needs the header `Authorization: Bearer TOKEN` with the token of http.control.token_file",
            );
            r.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                header::HeaderValue::from_static("Bearer"),
            );
            Err(r)
        }
    }
}

/// Sends a command to the core thread and answers with what it did.
async fn command(s: &AppState, command: Command) -> Response {
    let Some((_, tx)) = &s.shared.control else {
        return error(StatusCode::FORBIDDEN, "control is off");
    };
    let answer = match tx.send(command) {
        Ok(a) => a,
        Err(e) => return error(StatusCode::SERVICE_UNAVAILABLE, e.to_string()),
    };
    match tokio::time::timeout(ANSWER_LIMIT, answer).await {
        Ok(Ok(Ok(done))) => Json(done).into_response(),
        Ok(Ok(Err(refused @ Refused::NotRecording))) => {
            error(StatusCode::CONFLICT, refused.to_string())
        }
        Ok(Ok(Err(refused))) => error(StatusCode::SERVICE_UNAVAILABLE, refused.to_string()),
        Ok(Err(_)) => error(
            StatusCode::SERVICE_UNAVAILABLE,
            Refused::Stopping.to_string(),
        ),
        Err(_) => error(
            StatusCode::GATEWAY_TIMEOUT,
            "the core did not answer within 2 s",
        ),
    }
}

async fn mark(State(s): State<AppState>, headers: HeaderMap, body: axum::body::Bytes) -> Response {
    if let Err(r) = authorize(&s, &headers) {
        return r;
    }
    let body: MarkBody = if body.is_empty() {
        MarkBody {
            text: String::new(),
        }
    } else {
        match serde_json::from_slice(&body) {
            Ok(b) => b,
            Err(e) => {
                return error(
                    StatusCode::BAD_REQUEST,
                    format!("the body must be {{\"text\": \"...\"}}: {e}"),
                )
            }
        }
    };
    if body.text.chars().count() > MAX_MARK_CHARS {
        return error(
            StatusCode::BAD_REQUEST,
            format!("text: at most {MAX_MARK_CHARS} characters"),
        );
    }
    command(&s, Command::Mark { text: body.text }).await
}

async fn stop_recording(State(s): State<AppState>, headers: HeaderMap) -> Response {
    match authorize(&s, &headers) {
        Ok(()) => command(&s, Command::StopRecording).await,
        Err(r) => r,
    }
}

async fn start_recording(State(s): State<AppState>, headers: HeaderMap) -> Response {
    match authorize(&s, &headers) {
        Ok(()) => command(&s, Command::StartRecording).await,
        Err(r) => r,
    }
}
