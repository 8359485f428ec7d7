//! TLS with client certificates and zenoh access control for a session's `[net]`
//! (`docs/SECURITY.md`).
//!
//! Every node of a secured network holds a certificate signed by the network's CA, and the
//! certificate's common name is the node's identity (`learner`, `vehicle-sim-0`, `recorder`).
//! Links are `tls/` endpoints with mutual authentication: a peer without a certificate of that
//! CA cannot open a link at all. What an authenticated identity may do is decided by the
//! access-control file (zenoh's `access_control`, subjects keyed by `cert_common_names`),
//! which each node applies to the messages crossing its own links: in
//! `docs/examples/acl.json5` only `learner` may put on `hdsac/v1/*/act`.
//!
//! The files are checked here before zenoh sees them, so that a wrong path, a file that is
//! not PEM, a key that does not belong to its certificate, a certificate the CA did not sign
//! or an access-control file zenoh cannot read fail with an error naming the file (zenoh
//! itself would only fail each link, silently, and retry).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use rustls::RootCertStore;
use rustls::crypto::CryptoProvider;
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer, UnixTime};
use rustls::server::WebPkiClientVerifier;
use rustls::sign::CertifiedKey;

use crate::config::{NetConfig, TlsConfig};

/// A security setting that cannot be used; every variant names the file or endpoint.
#[derive(Debug, thiserror::Error)]
pub enum SecurityError {
    // `error`, not `source`: the message already says it, a source would repeat it.
    #[error("cannot read the {what} {path}: {error}")]
    Read {
        what: &'static str,
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{path} is not a valid {what}: {message}")]
    Invalid {
        what: &'static str,
        path: PathBuf,
        message: String,
    },
    #[error("endpoint {endpoint}: {reason}")]
    Endpoint { endpoint: String, reason: String },
}

const CA: &str = "TLS CA certificate (PEM)";
const CERT: &str = "TLS certificate (PEM)";
const KEY: &str = "TLS private key (PEM)";
const ACL: &str = "access-control file (zenoh access_control, JSON5)";

/// Endpoints and TLS settings agree: with `[net.tls]` every endpoint is `tls/` (a `tcp/` one
/// would be a door without a lock), and a `tls/` endpoint needs `[net.tls]`.
///
/// # Errors
/// [`SecurityError::Endpoint`] for the first endpoint that does not fit.
pub fn check_endpoints(net: &NetConfig) -> Result<(), SecurityError> {
    for (side, endpoints) in [("listen", &net.listen), ("connect", &net.connect)] {
        for e in endpoints {
            let is_tls = e.starts_with("tls/");
            if net.tls.is_some() && !is_tls {
                return Err(SecurityError::Endpoint {
                    endpoint: e.clone(),
                    reason: format!(
                        "[net.tls] is set, so every endpoint must be tls/HOST:PORT; this \
                         {side} endpoint would accept unauthenticated peers (set net.{side} to \
                         tls/ endpoints, or to [] when this process needs none)"
                    ),
                });
            }
            if net.tls.is_none() && is_tls {
                return Err(SecurityError::Endpoint {
                    endpoint: e.clone(),
                    reason: "a tls/ endpoint needs [net.tls] (ca, cert, key)".into(),
                });
            }
        }
    }
    Ok(())
}

fn read(path: &Path, what: &'static str) -> Result<Vec<u8>, SecurityError> {
    std::fs::read(path).map_err(|error| SecurityError::Read {
        what,
        path: path.to_owned(),
        error,
    })
}

fn invalid(path: &Path, what: &'static str, message: impl std::fmt::Display) -> SecurityError {
    SecurityError::Invalid {
        what,
        path: path.to_owned(),
        message: message.to_string(),
    }
}

fn certificates(
    path: &Path,
    what: &'static str,
) -> Result<Vec<CertificateDer<'static>>, SecurityError> {
    let bytes = read(path, what)?;
    let certs = CertificateDer::pem_slice_iter(&bytes)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| invalid(path, what, e))?;
    if certs.is_empty() {
        return Err(invalid(path, what, "no CERTIFICATE block in it"));
    }
    Ok(certs)
}

/// A path as zenoh's config wants it: a JSON string.
fn json_path(path: &Path, what: &'static str) -> Result<String, SecurityError> {
    let s = path
        .to_str()
        .ok_or_else(|| invalid(path, what, "the path is not UTF-8"))?;
    serde_json::to_string(s).map_err(|e| invalid(path, what, e))
}

/// The *ring* provider, the one zenoh's TLS link uses. Deprecated in rustls 0.23.48 for
/// lacking post-quantum key exchange; here it only parses keys and verifies signatures.
#[allow(deprecated)]
fn ring_provider() -> CryptoProvider {
    rustls::crypto::ring::default_provider()
}

/// Checks the TLS files of `tls`: the CA parses, the certificate parses and was signed by
/// that CA (for client authentication, valid now), the key parses and belongs to the
/// certificate.
///
/// # Errors
/// [`SecurityError`] naming the first file that is unreadable or wrong.
pub fn check_tls_files(tls: &TlsConfig) -> Result<(), SecurityError> {
    let provider = Arc::new(ring_provider());
    let mut roots = RootCertStore::empty();
    let (added, _ignored) = roots.add_parsable_certificates(certificates(&tls.ca, CA)?);
    if added == 0 {
        return Err(invalid(&tls.ca, CA, "no usable CA certificate in it"));
    }
    let chain = certificates(&tls.cert, CERT)?;
    let key_bytes = read(&tls.key, KEY)?;
    let key = PrivateKeyDer::from_pem_slice(&key_bytes).map_err(|e| invalid(&tls.key, KEY, e))?;
    check_key(&chain, key, &provider, tls)?;
    let verifier = WebPkiClientVerifier::builder_with_provider(roots.into(), provider)
        .build()
        .map_err(|e| invalid(&tls.ca, CA, e))?;
    let (end_entity, intermediates) = chain.split_first().ok_or_else(|| {
        // certificates() never returns an empty chain.
        invalid(&tls.cert, CERT, "no CERTIFICATE block in it")
    })?;
    verifier
        .verify_client_cert(end_entity, intermediates, UnixTime::now())
        .map_err(|e| {
            invalid(
                &tls.cert,
                CERT,
                format!(
                    "not accepted by the CA {} as a client certificate: {e}",
                    tls.ca.display()
                ),
            )
        })?;
    Ok(())
}

fn check_key(
    chain: &[CertificateDer<'static>],
    key: PrivateKeyDer<'static>,
    provider: &CryptoProvider,
    tls: &TlsConfig,
) -> Result<(), SecurityError> {
    CertifiedKey::from_der(chain.to_vec(), key, provider)
        .map(|_| ())
        .map_err(|e| match e {
            rustls::Error::InconsistentKeys(_) => invalid(
                &tls.key,
                KEY,
                format!(
                    "it is not the key of the certificate {}",
                    tls.cert.display()
                ),
            ),
            e => invalid(&tls.key, KEY, e),
        })
}

/// Sets zenoh's TLS link config from `tls` (checked with [`check_tls_files`] first): the
/// node's one certificate serves both as listener and as client certificate, client
/// certificates are required (mTLS), and links close when a peer's certificate expires.
///
/// # Errors
/// [`SecurityError`] for an unusable file (or a setting zenoh refuses), naming the file.
pub fn apply_tls(c: &mut zenoh::Config, tls: &TlsConfig) -> Result<(), SecurityError> {
    check_tls_files(tls)?;
    let ca = json_path(&tls.ca, CA)?;
    let cert = json_path(&tls.cert, CERT)?;
    let key = json_path(&tls.key, KEY)?;
    let verify = if tls.verify_name { "true" } else { "false" };
    let settings: [(&str, &str, &Path, &'static str); 8] = [
        ("root_ca_certificate", &ca, &tls.ca, CA),
        ("listen_certificate", &cert, &tls.cert, CERT),
        ("listen_private_key", &key, &tls.key, KEY),
        ("connect_certificate", &cert, &tls.cert, CERT),
        ("connect_private_key", &key, &tls.key, KEY),
        ("enable_mtls", "true", &tls.cert, CERT),
        ("verify_name_on_connect", verify, &tls.cert, CERT),
        ("close_link_on_expiration", "true", &tls.cert, CERT),
    ];
    for (name, value, path, what) in settings {
        c.insert_json5(&format!("transport/link/tls/{name}"), value)
            .map_err(|e| invalid(path, what, format!("zenoh refused {name}: {e}")))?;
    }
    Ok(())
}

/// Sets zenoh's `access_control` from the JSON5 file at `path` and turns it on (naming a file
/// enables it, whatever its `enabled` says).
///
/// # Errors
/// [`SecurityError`] when the file cannot be read or zenoh does not accept it (unknown
/// fields, wrong message or permission names, bad key expressions).
pub fn apply_acl(c: &mut zenoh::Config, path: &Path) -> Result<(), SecurityError> {
    let bytes = read(path, ACL)?;
    let text = String::from_utf8(bytes).map_err(|e| invalid(path, ACL, e))?;
    c.insert_json5("access_control", &text)
        .map_err(|e| invalid(path, ACL, e))?;
    c.insert_json5("access_control/enabled", "true")
        .map_err(|e| invalid(path, ACL, e))?;
    Ok(())
}
