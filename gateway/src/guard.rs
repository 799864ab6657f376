//! The HTTP listener's guards against the browser on the same machine (docs/security.md),
//! sans-I/O: request headers in, a decision out.
//!
//! - **DNS rebinding.** A page whose name an attacker points at 127.0.0.1 is same-origin
//!   with the gateway, so the browser lets it read the answers. Its requests carry the
//!   attacker's name in `Host`: only the listener's own names are answered
//!   ([`host_allowed`]): an IP literal (a rebinding needs a name), `localhost`, and the names
//!   given with `--allow-host`.
//! - **Cross-site request forgery.** A page can make the browser send a form or a `no-cors`
//!   request anywhere, with the user's cookies (a page on another port of 127.0.0.1 is even
//!   same-site). It cannot forge `Origin` or `Referer`, nor send a JSON body or a custom
//!   header without a preflight, which the gateway never grants (no CORS). So a request that
//!   changes anything needs an `Origin` (or, lacking one, a `Referer`) of the gateway's own
//!   origin ([`origin_of_request`]); and one signed in by cookie also a JSON body or the
//!   [`CSRF_HEADER`] ([`cookie_request_is_scripted`]). A client with neither header is not a
//!   browser: it must then bring the bearer token, which a page cannot attach.

/// The header the fitting page sends with each request it makes (a page elsewhere cannot
/// add it to a form or a `no-cors` request).
pub const CSRF_HEADER: &str = "x-myohand-request";

/// Where a request says it comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Origin {
    /// `Origin` (or `Referer`) is this gateway's own origin.
    Same,
    /// Another origin, `null`, or one that cannot be read.
    Foreign,
    /// Neither header: not a browser's request.
    Absent,
}

/// The host name a `Host` header gives, without its port, lower-case: `None` for a value that
/// is not a host (empty, a bad port, a bracket left open).
pub fn host_name(host: &str) -> Option<String> {
    let host = host.trim();
    let (name, port) = if let Some(rest) = host.strip_prefix('[') {
        let (inside, after) = rest.split_once(']')?;
        let port = match after {
            "" => None,
            a => Some(a.strip_prefix(':')?),
        };
        (format!("[{inside}]"), port)
    } else {
        match host.rsplit_once(':') {
            Some((n, p)) => (n.to_string(), Some(p)),
            None => (host.to_string(), None),
        }
    };
    if let Some(p) = port {
        if !p.bytes().all(|b| b.is_ascii_digit()) || p.parse::<u16>().is_err() {
            return None;
        }
    }
    let name = name.strip_suffix('.').unwrap_or(&name).to_ascii_lowercase();
    let ok = !name.is_empty()
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || b"-._[]:".contains(&b))
        && (!name.contains(':') || name.starts_with('['));
    ok.then_some(name)
}

/// Whether a name is an IP address literal (`127.0.0.1`, `[::1]`).
fn is_ip_literal(name: &str) -> bool {
    match name.strip_prefix('[').and_then(|n| n.strip_suffix(']')) {
        Some(v6) => v6.parse::<std::net::Ipv6Addr>().is_ok(),
        None => name.parse::<std::net::Ipv4Addr>().is_ok(),
    }
}

/// Whether the listener answers a request whose `Host` is `host`: an IP literal, `localhost`,
/// or one of `allowed` (`--allow-host`, compared without case). A request with no `Host` (an
/// HTTP/1.0 client's) is not a browser's and is answered.
pub fn host_allowed(host: Option<&str>, allowed: &[String]) -> bool {
    let Some(host) = host else { return true };
    let Some(name) = host_name(host) else { return false };
    is_ip_literal(&name)
        || name == "localhost"
        || allowed.iter().any(|a| a.trim_end_matches('.').eq_ignore_ascii_case(&name))
}

/// The origin (`scheme://host[:port]`) a `Referer` URL is of.
fn referer_origin(referer: &str) -> Option<&str> {
    let (scheme, rest) = referer.split_once("://")?;
    let end = rest.find(['/', '?', '#']).unwrap_or(rest.len());
    Some(&referer[..scheme.len() + 3 + end])
}

/// Where the request comes from, by its `Origin`, else its `Referer`, against the gateway's
/// own origin: `http://` and the request's `Host` (already checked by [`host_allowed`]).
pub fn origin_of_request(origin: Option<&str>, referer: Option<&str>, host: Option<&str>) -> Origin {
    let own = |o: &str| host.is_some_and(|h| o.trim().eq_ignore_ascii_case(&format!("http://{}", h.trim())));
    match (origin, referer) {
        (Some(o), _) => {
            if own(o) {
                Origin::Same
            } else {
                Origin::Foreign
            }
        }
        (None, Some(r)) => match referer_origin(r.trim()) {
            Some(o) if own(o) => Origin::Same,
            _ => Origin::Foreign,
        },
        (None, None) => Origin::Absent,
    }
}

/// Whether the request could only have been made by a script of the page itself: a JSON
/// body, or the [`CSRF_HEADER`]; a form or a `no-cors` request can have neither.
pub fn cookie_request_is_scripted(content_type: Option<&str>, csrf_header: bool) -> bool {
    csrf_header
        || content_type
            .is_some_and(|c| c.split(';').next().unwrap_or("").trim().eq_ignore_ascii_case("application/json"))
}

/// Whether an HTTP method changes something (anything but GET, HEAD and OPTIONS).
pub fn changes_state(method: &str) -> bool {
    !matches!(method, "GET" | "HEAD" | "OPTIONS")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_listeners_own_names_are_answered() {
        let allowed = vec!["hand-bench.local".to_string()];
        for ok in [
            "127.0.0.1:8080",
            "127.0.0.1",
            "localhost:8080",
            "LOCALHOST",
            "localhost.",
            "[::1]:8080",
            "[::1]",
            "192.168.1.20:8080",
            "hand-bench.local:8080",
            "Hand-Bench.Local",
        ] {
            assert!(host_allowed(Some(ok), &allowed), "{ok}");
        }
        for refused in [
            "evil.example:8080",
            "evil.example",
            "localhost.evil.example",
            "127.0.0.1.nip.io:8080",
            "7f000001.rbndr.us",
            "",
            ":8080",
            "127.0.0.1:80a",
            "127.0.0.1:123456",
            "[::2]:80081",
            "127.0.0.1:65536",
            "127.0.0.1:+80",
            "[::1",
            "[::1]x",
            "[not-an-ip]",
            "::1",
            "hand-bench.local.evil",
            "a b",
        ] {
            assert!(!host_allowed(Some(refused), &allowed), "{refused:?}");
        }
        assert!(host_allowed(None, &[]), "no Host: not a browser");
    }

    #[test]
    fn a_request_is_of_the_gateways_origin_only_by_its_own_origin_or_referer() {
        let h = Some("127.0.0.1:8080");
        assert_eq!(origin_of_request(Some("http://127.0.0.1:8080"), None, h), Origin::Same);
        assert_eq!(origin_of_request(Some("HTTP://127.0.0.1:8080"), None, h), Origin::Same);
        for foreign in [
            "http://127.0.0.1:9999",
            "http://localhost:8080",
            "https://127.0.0.1:8080",
            "null",
            "",
            "http://127.0.0.1:8080.evil",
        ] {
            assert_eq!(origin_of_request(Some(foreign), None, h), Origin::Foreign, "{foreign}");
        }
        // The Origin decides when both are there.
        assert_eq!(origin_of_request(Some("http://evil.example"), Some("http://127.0.0.1:8080/"), h), Origin::Foreign);
        assert_eq!(origin_of_request(None, Some("http://127.0.0.1:8080/?x=1"), h), Origin::Same);
        assert_eq!(origin_of_request(None, Some("http://127.0.0.1:8080"), h), Origin::Same);
        assert_eq!(origin_of_request(None, Some("http://127.0.0.1:80801/"), h), Origin::Foreign);
        assert_eq!(origin_of_request(None, Some("http://127.0.0.1:8080@evil.example/"), h), Origin::Foreign);
        assert_eq!(origin_of_request(None, Some("not a url"), h), Origin::Foreign);
        assert_eq!(origin_of_request(None, None, h), Origin::Absent);
        assert_eq!(origin_of_request(Some("http://x"), None, None), Origin::Foreign, "no Host, no own origin");
    }

    #[test]
    fn a_cookie_request_is_scripted_only_with_json_or_the_header() {
        assert!(cookie_request_is_scripted(Some("application/json"), false));
        assert!(cookie_request_is_scripted(Some("Application/JSON; charset=utf-8"), false));
        assert!(cookie_request_is_scripted(None, true));
        for form in [
            "text/plain",
            "application/x-www-form-urlencoded",
            "multipart/form-data; boundary=x",
            "application/json-seq",
        ] {
            assert!(!cookie_request_is_scripted(Some(form), false), "{form}");
        }
        assert!(!cookie_request_is_scripted(None, false));
        assert!(changes_state("POST") && changes_state("PUT") && changes_state("DELETE") && changes_state("PATCH"));
        assert!(!changes_state("GET") && !changes_state("HEAD") && !changes_state("OPTIONS"));
    }
}
