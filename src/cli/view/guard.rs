//! Who may drive the viewer. Any web page the lab PC's browser opens can send requests to
//! `127.0.0.1:8765`; two rules keep those from the daemon:
//! - **Host**: every request must name the address the viewer listens on (or `localhost`
//!   on loopback, or a name given with `--host`); anything else is 421. A DNS-rebinding page
//!   reaches the port under its own host name, so it is refused here, reads included.
//! - **Same origin on every change**: a POST must carry an `Origin` that is this viewer
//!   and the per-run token the page was served with (header [`TOKEN_HEADER`]); a foreign or
//!   missing Origin, or a wrong token, is 403. A cross-site form can set neither, and a
//!   script of another origin cannot send the header without a CORS preflight, which this
//!   server never grants.

use axum::http::{header, HeaderMap, Method, StatusCode};
use std::net::SocketAddr;

/// The header the page sends its token in.
pub const TOKEN_HEADER: &str = "x-pptof-token";

/// The rules for one run of the viewer.
#[derive(Debug, Clone)]
pub struct Guard {
    /// Host header values accepted (lowercase, with the port where one is needed).
    hosts: Vec<String>,
    /// Listening on every address: any IP literal with the port is this viewer too (a
    /// literal cannot be rebound; names still must be listed).
    any_ip: bool,
    port: u16,
    /// The per-run token (hex), embedded in the page.
    pub token: String,
}

/// Why a request was refused: its status and the words the client is shown.
pub type Refusal = (StatusCode, String);

impl Guard {
    /// The rules for a viewer listening on `addr` (its real port, after binding), reached
    /// also under the names in `extra` (e.g. the lab PC's host name).
    pub fn new(addr: SocketAddr, extra: &[String], token: String) -> Guard {
        let port = addr.port();
        let with_port = |h: &str| {
            let mut v = vec![format!("{h}:{port}")];
            if port == 80 {
                v.push(h.to_string());
            }
            v
        };
        let ip = match addr.ip() {
            std::net::IpAddr::V6(v6) => format!("[{v6}]"),
            v4 => v4.to_string(),
        };
        let mut hosts = with_port(&ip);
        if addr.ip().is_loopback() || addr.ip().is_unspecified() {
            hosts.extend(with_port("localhost"));
        }
        for h in extra {
            hosts.extend(with_port(&h.to_ascii_lowercase()));
        }
        Guard {
            hosts,
            any_ip: addr.ip().is_unspecified(),
            port,
            token,
        }
    }

    /// Whether `host` (a Host header's value) names this viewer.
    fn host_ok(&self, host: &str) -> bool {
        let host = host.to_ascii_lowercase();
        if self.hosts.contains(&host) {
            return true;
        }
        if !self.any_ip {
            return false;
        }
        // `[v6]:port`, `[v6]`, `v4:port` or `v4` (no port: 80).
        let (name, port) = match host.strip_prefix('[') {
            Some(rest) => match rest.split_once(']') {
                Some((n, "")) => (n, Some(80)),
                Some((n, p)) => (n, p.strip_prefix(':').and_then(|p| p.parse().ok())),
                None => return false,
            },
            None => match host.rsplit_once(':') {
                Some((n, p)) => (n, p.parse().ok()),
                None => (host.as_str(), Some(80)),
            },
        };
        port == Some(self.port) && name.parse::<std::net::IpAddr>().is_ok()
    }

    /// Pass or refuse a request by its method and headers.
    pub fn check(&self, method: &Method, headers: &HeaderMap) -> Result<(), Refusal> {
        let text = |name: header::HeaderName| {
            headers
                .get(&name)
                .and_then(|v| v.to_str().ok())
                .map(str::trim)
        };
        let host = text(header::HOST).unwrap_or("");
        if !self.host_ok(host) {
            return Err((
                StatusCode::MISDIRECTED_REQUEST,
                format!(
                    "this viewer answers only to http://{}/ (Host {host:?} refused: another \
                     site's name for this address); with --host NAME it answers to NAME too",
                    self.hosts[0]
                ),
            ));
        }
        if matches!(*method, Method::GET | Method::HEAD) {
            return Ok(());
        }
        let origin = text(header::ORIGIN);
        let same = origin
            .and_then(|o| o.strip_prefix("http://"))
            .is_some_and(|o| o.eq_ignore_ascii_case(host));
        if !same {
            return Err((
                StatusCode::FORBIDDEN,
                format!(
                    "a change needs this page's own origin (http://{host}); Origin {} refused",
                    origin.map_or("missing".into(), |o| format!("{o:?}"))
                ),
            ));
        }
        let token = text(header::HeaderName::from_static(TOKEN_HEADER));
        if !token.is_some_and(|t| constant_time_eq(t.as_bytes(), self.token.as_bytes())) {
            return Err((
                StatusCode::FORBIDDEN,
                "a change needs the token of this run's page (reload the page)".into(),
            ));
        }
        Ok(())
    }
}

/// Compare without stopping at the first difference (the token's bytes do not leak by
/// timing).
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// A fresh token: 16 bytes from the kernel's random source, as hex.
pub fn new_token() -> std::io::Result<String> {
    use std::io::Read;
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn headers(pairs: &[(&'static str, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.insert(*k, v.parse().unwrap());
        }
        h
    }

    fn loopback() -> Guard {
        Guard::new("127.0.0.1:8765".parse().unwrap(), &[], "abc123".into())
    }

    #[test]
    fn reads_need_only_the_right_host() {
        let g = loopback();
        for host in ["127.0.0.1:8765", "localhost:8765", "LOCALHOST:8765"] {
            assert!(g.check(&Method::GET, &headers(&[("host", host)])).is_ok());
        }
        for host in [
            "rebind.evil.example:8765",
            "127.0.0.1:8766",
            "127.0.0.1",
            "",
        ] {
            let e = g
                .check(&Method::GET, &headers(&[("host", host)]))
                .unwrap_err();
            assert_eq!(e.0, StatusCode::MISDIRECTED_REQUEST, "{host}");
        }
        assert_eq!(
            g.check(&Method::GET, &HeaderMap::new()).unwrap_err().0,
            StatusCode::MISDIRECTED_REQUEST
        );
    }

    #[test]
    fn a_change_needs_the_same_origin_and_the_token() {
        let g = loopback();
        let ok = [
            ("host", "127.0.0.1:8765"),
            ("origin", "http://127.0.0.1:8765"),
            (TOKEN_HEADER, "abc123"),
        ];
        assert!(g.check(&Method::POST, &headers(&ok)).is_ok());
        let forbidden = |h: &[(&'static str, &str)]| {
            assert_eq!(
                g.check(&Method::POST, &headers(h)).unwrap_err().0,
                StatusCode::FORBIDDEN,
                "{h:?}"
            )
        };
        forbidden(&[
            ("host", "127.0.0.1:8765"),
            ("origin", "http://evil.example"),
            (TOKEN_HEADER, "abc123"),
        ]);
        forbidden(&[("host", "127.0.0.1:8765"), (TOKEN_HEADER, "abc123")]);
        forbidden(&[
            ("host", "127.0.0.1:8765"),
            ("origin", "null"),
            (TOKEN_HEADER, "abc123"),
        ]);
        forbidden(&[
            ("host", "127.0.0.1:8765"),
            ("origin", "http://127.0.0.1:8765"),
        ]);
        forbidden(&[
            ("host", "127.0.0.1:8765"),
            ("origin", "http://127.0.0.1:8765"),
            (TOKEN_HEADER, "abc124"),
        ]);
        // The origin of another port on the same machine is another site.
        forbidden(&[
            ("host", "127.0.0.1:8765"),
            ("origin", "http://127.0.0.1:9000"),
            (TOKEN_HEADER, "abc123"),
        ]);
    }

    #[test]
    fn on_every_address_ip_literals_pass_and_names_only_when_listed() {
        let g = Guard::new(
            "0.0.0.0:8765".parse().unwrap(),
            &["LabPC".into()],
            "t".into(),
        );
        for host in [
            "192.0.2.7:8765",
            "[2001:db8::1]:8765",
            "labpc:8765",
            "localhost:8765",
        ] {
            assert!(
                g.check(&Method::GET, &headers(&[("host", host)])).is_ok(),
                "{host}"
            );
        }
        for host in ["192.0.2.7:9999", "evil.example:8765", "192.0.2.7"] {
            assert!(
                g.check(&Method::GET, &headers(&[("host", host)])).is_err(),
                "{host}"
            );
        }
        let v6 = Guard::new("[::1]:8765".parse().unwrap(), &[], "t".into());
        assert!(v6
            .check(&Method::GET, &headers(&[("host", "[::1]:8765")]))
            .is_ok());
    }

    #[test]
    fn tokens_are_fresh_hex() {
        let (a, b) = (new_token().unwrap(), new_token().unwrap());
        assert_eq!(a.len(), 32);
        assert!(a.bytes().all(|c| c.is_ascii_hexdigit()));
        assert_ne!(a, b);
    }
}
