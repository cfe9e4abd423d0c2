//! Who may talk to a server: the rules `serve` and `serve-llm` share, so both refuse the same
//! requests. A request a web page of another site could have made is refused first (a foreign
//! `Origin`, `Sec-Fetch-Site: cross-site`, a POST that is not `application/json`: a page cannot
//! send that without the browser asking first); then, with a token, every request must carry
//! `Authorization: Bearer TOKEN`; without one the server is on loopback and answers only
//! loopback host names, so a web page cannot reach it through DNS rebinding
//! (docs/reliability.md row 17).

use axum::extract::Request;
use axum::http::{Method, StatusCode, header};

/// Why a request is refused: its status and a sentence for the client.
pub type Refusal = (StatusCode, String);

/// Check `request` against the rules, with `token` the server's secret if it has one.
pub fn admit(request: &Request, token: Option<&str>) -> Result<(), Refusal> {
    cross_site(request)?;
    match token {
        Some(token) => {
            let given = request.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok());
            let given = given.and_then(|v| v.strip_prefix("Bearer ")).unwrap_or_default();
            if !same_secret(given.as_bytes(), token.as_bytes()) {
                return Err((
                    StatusCode::UNAUTHORIZED,
                    "missing or wrong token: send Authorization: Bearer TOKEN".into(),
                ));
            }
        }
        None => {
            let host = request.headers().get(header::HOST).and_then(|v| v.to_str().ok()).unwrap_or_default();
            let name = host.rsplit_once(':').map_or(host, |(name, _)| name);
            if !["127.0.0.1", "localhost", "[::1]"].contains(&name) {
                return Err((StatusCode::FORBIDDEN, format!("Host '{host}' is not loopback; serve with --token")));
            }
        }
    }
    Ok(())
}

/// A request a web page of another site could have made.
fn cross_site(request: &Request) -> Result<(), Refusal> {
    let headers = request.headers();
    let text = |name: &str| headers.get(name).and_then(|v| v.to_str().ok()).unwrap_or_default();
    if text("sec-fetch-site").eq_ignore_ascii_case("cross-site") {
        return Err((StatusCode::FORBIDDEN, "a cross-site request is refused (Sec-Fetch-Site: cross-site)".into()));
    }
    if let Some(origin) = headers.get(header::ORIGIN) {
        let origin = origin.to_str().unwrap_or_default();
        let host = text("host");
        let same = origin
            .strip_prefix("http://")
            .or_else(|| origin.strip_prefix("https://"))
            .is_some_and(|rest| !host.is_empty() && rest.eq_ignore_ascii_case(host));
        if !same {
            return Err((StatusCode::FORBIDDEN, format!("Origin '{origin}' is not this server ({host})")));
        }
    }
    if request.method() == Method::POST {
        let kind = text("content-type");
        let json = kind.split(';').next().is_some_and(|k| k.trim().eq_ignore_ascii_case("application/json"));
        if !json {
            return Err((
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "a POST carries a JSON body with Content-Type: application/json".into(),
            ));
        }
    }
    Ok(())
}

/// Compare a given token with the secret in time independent of where they differ.
fn same_secret(given: &[u8], secret: &[u8]) -> bool {
    given.len() == secret.len() && given.iter().zip(secret).fold(0u8, |acc, (a, b)| acc | (a ^ b)) == 0
}
