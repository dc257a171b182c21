//! The server's limits against a client that asks too much: concurrent connections, request
//! rate per client address, request body size and WebSocket clients.
//!
//! - **Connections**: [`CappedListener`] accepts at most `max_connections` at a time; one more
//!   is closed at once (counted), so a flood of idle connections cannot use up the daemon's
//!   file descriptors. The request head is bounded by hyper (at most 100 headers and about
//!   400 KB; beyond that the answer is 431 or the connection is closed).
//! - **Rate**: a token bucket per client IP address ([`RateLimiter`]): `rate_burst_requests`
//!   requests at once, refilled at `rate_limit_per_s`; a request that finds the bucket empty
//!   gets 429 with `Retry-After` (whole seconds until a token is back) and reaches no handler.
//!   The operator page asks about 2.5 times a second, far below the default.
//! - **Bodies**: every route refuses a body over `max_body_bytes` with 413 (tower-http's
//!   `RequestBodyLimitLayer`, before a handler runs); the control endpoints keep their own
//!   smaller limit.
//! - **WebSocket clients**: at most `max_websocket_clients` streams at a time; one more gets
//!   503 before the upgrade (counted).

use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Instant;

use axum::extract::{ConnectInfo, Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};

/// The limits of the HTTP server (`[http]` in the config).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HttpLimits {
    /// Largest request body on any route (bytes).
    pub max_body_bytes: usize,
    /// Requests a second each client address may make, sustained.
    pub rate_limit_per_s: f64,
    /// Requests a client address may make at once before the rate holds it.
    pub rate_burst_requests: u32,
    /// Connections open at a time.
    pub max_connections: usize,
    /// WebSocket streams open at a time.
    pub max_websocket_clients: usize,
}

impl Default for HttpLimits {
    fn default() -> Self {
        HttpLimits {
            max_body_bytes: 64 << 10,
            rate_limit_per_s: 50.0,
            rate_burst_requests: 100,
            max_connections: 64,
            max_websocket_clients: 16,
        }
    }
}

/// What the limits refused, since the server started.
#[derive(Debug, Default)]
pub(super) struct LimitCounters {
    pub(super) rate_limited: AtomicU64,
    pub(super) connections_refused: AtomicU64,
    pub(super) websocket_refused: AtomicU64,
}

/// The counts of [`LimitCounters`] at one moment.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct LimitCounts {
    /// Requests answered 429.
    pub requests_rate_limited: u64,
    /// Connections closed at once because `max_connections` were open.
    pub connections_refused: u64,
    /// WebSocket clients answered 503 because `max_websocket_clients` were streaming.
    pub websocket_clients_refused: u64,
}

impl LimitCounters {
    pub(super) fn snapshot(&self) -> LimitCounts {
        LimitCounts {
            requests_rate_limited: self.rate_limited.load(Ordering::Relaxed),
            connections_refused: self.connections_refused.load(Ordering::Relaxed),
            websocket_clients_refused: self.websocket_refused.load(Ordering::Relaxed),
        }
    }
}

/// One client address's bucket.
#[derive(Debug, Clone, Copy)]
struct Bucket {
    tokens: f64,
    at: Instant,
}

/// Client addresses kept before the full buckets are forgotten.
const MAX_TRACKED_CLIENTS: usize = 4096;

/// A token bucket per client IP address.
#[derive(Debug)]
pub(super) struct RateLimiter {
    rate_per_s: f64,
    burst: f64,
    buckets: Mutex<HashMap<IpAddr, Bucket>>,
}

impl RateLimiter {
    pub(super) fn new(rate_per_s: f64, burst: u32) -> RateLimiter {
        RateLimiter {
            rate_per_s,
            burst: f64::from(burst.max(1)),
            buckets: Mutex::new(HashMap::new()),
        }
    }

    /// Takes a token for `client` at `now`: `Ok` when there was one, else the seconds until
    /// the next one.
    pub(super) fn take(&self, client: IpAddr, now: Instant) -> Result<(), f64> {
        let mut buckets = self.buckets.lock().unwrap_or_else(|e| e.into_inner());
        if buckets.len() >= MAX_TRACKED_CLIENTS && !buckets.contains_key(&client) {
            // Forget the clients whose bucket has filled up again (they lose nothing).
            let (rate, burst) = (self.rate_per_s, self.burst);
            buckets.retain(|_, b| {
                b.tokens + now.saturating_duration_since(b.at).as_secs_f64() * rate < burst
            });
        }
        let bucket = buckets.entry(client).or_insert(Bucket {
            tokens: self.burst,
            at: now,
        });
        let refill = now.saturating_duration_since(bucket.at).as_secs_f64() * self.rate_per_s;
        bucket.tokens = (bucket.tokens + refill).min(self.burst);
        bucket.at = now;
        if bucket.tokens >= 1.0 {
            bucket.tokens -= 1.0;
            Ok(())
        } else {
            Err((1.0 - bucket.tokens) / self.rate_per_s)
        }
    }
}

/// The middleware of the rate limit: 429 with `Retry-After` when the client's bucket is
/// empty. A request without a peer address (no `ConnectInfo`) is not limited.
pub(super) async fn rate_limit(
    State(state): State<(Arc<RateLimiter>, Arc<LimitCounters>)>,
    request: Request,
    next: Next,
) -> Response {
    let (limiter, counters) = state;
    let peer = request
        .extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map(|c| c.0.ip());
    if let Some(ip) = peer {
        if let Err(wait_s) = limiter.take(ip, tokio::time::Instant::now().into_std()) {
            counters.rate_limited.fetch_add(1, Ordering::Relaxed);
            let retry_after_s = wait_s.ceil().max(1.0) as u64;
            let mut r = (
                StatusCode::TOO_MANY_REQUESTS,
                axum::Json(serde_json::json!({
                    "error": format!(
                        "too many requests from {ip}: at most {} a second (http.rate_limit_per_s), {} at once (http.rate_burst_requests)",
                        limiter.rate_per_s, limiter.burst
                    )
                })),
            )
                .into_response();
            r.headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(retry_after_s));
            return r;
        }
    }
    next.run(request).await
}

/// A slot of a limited count, given back when dropped.
#[derive(Debug)]
pub(super) struct Slot(Arc<AtomicUsize>);

impl Slot {
    /// Takes one of `max` slots of `used`, if one is free.
    pub(super) fn take(used: &Arc<AtomicUsize>, max: usize) -> Option<Slot> {
        used.fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
            (n < max).then_some(n + 1)
        })
        .ok()
        .map(|_| Slot(used.clone()))
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

/// A TCP listener that keeps at most `max` connections open; the one over is closed at once.
pub(super) struct CappedListener {
    pub(super) inner: TcpListener,
    pub(super) max: usize,
    pub(super) open: Arc<AtomicUsize>,
    pub(super) counters: Arc<LimitCounters>,
}

/// A connection that holds its slot of [`CappedListener`] while it lives.
pub(super) struct CappedStream {
    stream: TcpStream,
    _slot: Slot,
}

impl axum::serve::Listener for CappedListener {
    type Io = CappedStream;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        loop {
            let (stream, addr) = match self.inner.accept().await {
                Ok(a) => a,
                Err(e) => {
                    // As axum's own listener: out of descriptors and the like pass with time.
                    tracing::warn!(error = %e, "HTTP accept failed");
                    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
                    continue;
                }
            };
            match Slot::take(&self.open, self.max) {
                Some(slot) => {
                    let _ = stream.set_nodelay(true);
                    return (
                        CappedStream {
                            stream,
                            _slot: slot,
                        },
                        addr,
                    );
                }
                None => {
                    self.counters
                        .connections_refused
                        .fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(peer = %addr, max = self.max, "HTTP connection refused: http.max_connections are open");
                    drop(stream);
                }
            }
        }
    }

    fn local_addr(&self) -> std::io::Result<Self::Addr> {
        self.inner.local_addr()
    }
}

impl AsyncRead for CappedStream {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.stream).poll_read(cx, buf)
    }
}

impl AsyncWrite for CappedStream {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }
    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write_vectored(cx, bufs)
    }
    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn bucket_allows_the_burst_then_the_rate() {
        let limiter = RateLimiter::new(10.0, 5);
        let ip: IpAddr = [127, 0, 0, 1].into();
        let t0 = Instant::now();
        for _ in 0..5 {
            assert!(limiter.take(ip, t0).is_ok());
        }
        let wait = limiter.take(ip, t0).unwrap_err();
        assert!((wait - 0.1).abs() < 1e-9, "{wait}");
        // A tenth of a second later one token is back, and only one.
        let t1 = t0 + Duration::from_millis(100);
        assert!(limiter.take(ip, t1).is_ok());
        assert!(limiter.take(ip, t1).is_err());
        // Another address has its own bucket.
        assert!(limiter.take([10, 0, 0, 1].into(), t1).is_ok());
    }

    #[test]
    fn slots_are_given_back() {
        let used = Arc::new(AtomicUsize::new(0));
        let a = Slot::take(&used, 2).unwrap();
        let _b = Slot::take(&used, 2).unwrap();
        assert!(Slot::take(&used, 2).is_none());
        drop(a);
        assert!(Slot::take(&used, 2).is_some());
    }
}
