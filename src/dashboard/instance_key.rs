//! Requests one instance forwards to another (`forward.rs`) are signed with the key the
//! instances share (`[storage] instance_key_file`, at least 32 bytes): HMAC-SHA256 over the
//! method, the path and query, a time stamp, a nonce, the body's SHA-256 and the caller's
//! cookie and CSRF header, so a signature is good for that request of that caller only. The
//! receiver accepts a time stamp within [`MAX_SKEW`] of its clock and each nonce once
//! ([`SeenNonces`]): a captured request cannot be replayed. A request that claims to be
//! forwarded ([`super::forward::FORWARDED`]) without a valid signature is refused (403) and
//! logged; without the key, every such claim is.

use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use hmac::{Hmac, Mac};
use sha2::{Digest, Sha256};

/// The signature header: `t=<unix s>,n=<nonce hex>,s=<hmac hex>`.
pub const SIGNATURE: &str = "x-rehab-ilc-signature";

/// How far a forwarded request's time stamp may be from the receiver's clock.
pub const MAX_SKEW: Duration = Duration::from_secs(30);

/// The shortest key accepted [bytes].
pub const MIN_KEY_BYTES: usize = 32;

/// Nonces remembered at most (a flood of valid requests beyond it is refused, not a memory
/// leak).
const MAX_NONCES: usize = 100_000;

/// The instances' shared key.
#[derive(Clone)]
pub struct InstanceKey(Arc<Vec<u8>>);

impl std::fmt::Debug for InstanceKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("InstanceKey(..)")
    }
}

impl InstanceKey {
    /// The key in `path` (its bytes, surrounding whitespace trimmed); refused if shorter
    /// than [`MIN_KEY_BYTES`].
    pub fn read(path: &Path) -> Result<Self, String> {
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let text = bytes.trim_ascii();
        if text.len() < MIN_KEY_BYTES {
            return Err(format!(
                "{}: an instance key has at least {MIN_KEY_BYTES} bytes (e.g. `openssl rand -hex 32`)",
                path.display()
            ));
        }
        Ok(Self(Arc::new(text.to_vec())))
    }

    fn mac(&self, parts: &SignedParts<'_>, time: u64, nonce: &str) -> Hmac<Sha256> {
        let mut mac = <Hmac<Sha256> as Mac>::new_from_slice(&self.0).expect("any key length");
        for field in [
            parts.method.as_bytes(),
            parts.path.as_bytes(),
            time.to_string().as_bytes(),
            nonce.as_bytes(),
            &Sha256::digest(parts.body),
            &Sha256::digest(parts.cookie.as_bytes()),
            parts.csrf.as_bytes(),
        ] {
            mac.update(&(field.len() as u64).to_be_bytes());
            mac.update(field);
        }
        mac
    }

    /// The signature header's value for `parts` at `time` [Unix s].
    pub fn sign(&self, parts: &SignedParts<'_>, time: u64) -> String {
        let nonce = crate::accounts::random_token();
        let tag = self.mac(parts, time, &nonce).finalize().into_bytes();
        format!("t={time},n={nonce},s={}", hex(&tag))
    }

    /// Checks `header` (the signature) for `parts` at the receiver's `now` [Unix s]: the
    /// tag (compared in constant time), the time stamp's skew, the nonce unseen.
    pub fn check(
        &self,
        header: &str,
        parts: &SignedParts<'_>,
        now: u64,
        seen: &SeenNonces,
    ) -> Result<(), String> {
        let field = |name: &str| {
            header
                .split(',')
                .find_map(|kv| kv.trim().strip_prefix(name)?.strip_prefix('='))
                .ok_or_else(|| format!("no `{name}` in the signature"))
        };
        let time: u64 = field("t")?.parse().map_err(|_| "a bad time stamp")?;
        let nonce = field("n")?;
        let tag = unhex(field("s")?).ok_or("a bad signature")?;
        self.mac(parts, time, nonce)
            .verify_slice(&tag)
            .map_err(|_| "the signature does not match (another key, or the request changed)")?;
        if now.abs_diff(time) > MAX_SKEW.as_secs() {
            return Err(format!(
                "the time stamp is {} s from this instance's clock (at most {} s)",
                now.abs_diff(time),
                MAX_SKEW.as_secs()
            ));
        }
        seen.first_use(nonce, now)
    }
}

/// What a signature covers.
pub struct SignedParts<'a> {
    /// HTTP method.
    pub method: &'a str,
    /// Path and query.
    pub path: &'a str,
    /// The body.
    pub body: &'a [u8],
    /// The `Cookie` header (empty if none).
    pub cookie: &'a str,
    /// The CSRF header (empty if none).
    pub csrf: &'a str,
}

/// The nonces of the signed requests accepted within the last two [`MAX_SKEW`]s.
#[derive(Clone, Default)]
pub struct SeenNonces(Arc<Mutex<HashMap<String, u64>>>);

impl SeenNonces {
    fn first_use(&self, nonce: &str, now: u64) -> Result<(), String> {
        let mut seen = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        let horizon = now.saturating_sub(2 * MAX_SKEW.as_secs());
        if seen.len() >= MAX_NONCES {
            seen.retain(|_, at| *at >= horizon);
        }
        if seen.len() >= MAX_NONCES {
            return Err("too many forwarded requests at once".into());
        }
        if seen.insert(nonce.to_string(), now).is_some() {
            return Err("the request was replayed (its nonce was used before)".into());
        }
        Ok(())
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(text: &str) -> Option<Vec<u8>> {
    if text.len() % 2 != 0 {
        return None;
    }
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(text.get(i..i + 2)?, 16).ok())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(text: &str) -> InstanceKey {
        InstanceKey(Arc::new(text.as_bytes().to_vec()))
    }

    const PARTS: SignedParts<'static> = SignedParts {
        method: "POST",
        path: "/api/stations/s1/control",
        body: br#"{"action":"pause"}"#,
        cookie: "rehab_ilc_session=abc",
        csrf: "token",
    };

    /// A signature holds for its request once; another key, another body, another caller,
    /// a stale time stamp or a replay is refused.
    #[test]
    fn a_signature_holds_for_its_request_once() {
        let k = key("0123456789abcdef0123456789abcdef");
        let seen = SeenNonces::default();
        let s = k.sign(&PARTS, 1000);
        assert_eq!(k.check(&s, &PARTS, 1010, &seen), Ok(()));
        assert!(k
            .check(&s, &PARTS, 1010, &seen)
            .unwrap_err()
            .contains("replayed"));
        let other = key("fedcba9876543210fedcba9876543210");
        assert!(other
            .check(&k.sign(&PARTS, 1000), &PARTS, 1000, &seen)
            .is_err());
        for changed in [
            SignedParts {
                body: br#"{"action":"resume"}"#,
                ..PARTS
            },
            SignedParts {
                cookie: "rehab_ilc_session=other",
                ..PARTS
            },
            SignedParts {
                path: "/api/stations/s2/control",
                ..PARTS
            },
        ] {
            let s = k.sign(&PARTS, 1000);
            assert!(k.check(&s, &changed, 1000, &seen).is_err());
        }
        let s = k.sign(&PARTS, 1000);
        assert!(k
            .check(&s, &PARTS, 1031, &seen)
            .unwrap_err()
            .contains("time stamp"));
        assert!(k.check("t=1,n=00,s=zz", &PARTS, 1, &seen).is_err());
    }
}
