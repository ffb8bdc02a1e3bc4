//! OpenIGTLink over TLS 1.3 with client certificates (design §12): the
//! server's configuration from PEM files, a client's role from its
//! certificate, and why a handshake failed, by name, for the counts. The
//! bridge serves with it; the launcher loads the same files before it
//! starts anything, so a wrong file is refused by name at once.
//!
//! Neither OpenIGTLink nor 3D Slicer, PLUS or ProstateBRP authenticate
//! anyone; a client reaches a TLS port through stunnel on its own computer.
//! Only a certificate the client CA signed completes the handshake; its
//! subject's common name makes it an operator (`[security] operators`) or
//! a viewer.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use rustls::server::WebPkiClientVerifier;
use rustls::{CertificateError, ServerConfig, ServerConnection};

/// What an authenticated client may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Commands the robot (one at a time, as any controlling client).
    Operator,
    /// Watches; its commands are refused.
    Viewer,
}

impl Role {
    /// The name in logs and counts.
    pub fn name(self) -> &'static str {
        match self {
            Role::Operator => "operator",
            Role::Viewer => "viewer",
        }
    }
}

/// The three files a TLS port needs (the bridge's `--tls-cert`, `--tls-key`
/// and `--tls-client-ca`).
#[derive(Debug, Clone)]
pub struct TlsFiles {
    /// The robot's certificate chain (PEM), its own first.
    pub cert: PathBuf,
    /// Its private key (PEM), readable by its owner alone.
    pub key: PathBuf,
    /// The CA (PEM, one or several) whose certificates may connect.
    pub client_ca: PathBuf,
}

impl TlsFiles {
    /// The files of three flags given together (a process's clap makes
    /// them so); none without them.
    pub fn given(
        cert: Option<&PathBuf>,
        key: Option<&PathBuf>,
        client_ca: Option<&PathBuf>,
    ) -> Option<Self> {
        Some(Self {
            cert: cert?.clone(),
            key: key?.clone(),
            client_ca: client_ca?.clone(),
        })
    }
}

/// Why a TLS port could not be set up, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// A file that cannot be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A file that holds no usable PEM of the kind needed.
    #[error("{path}: {what}")]
    Pem {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        what: String,
    },
    /// A private key that others on this computer could read.
    #[error("{path}: mode {mode:o}: a private key must be readable by its owner alone (chmod 600)")]
    KeyMode {
        /// The key file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// rustls refused the configuration.
    #[error("{what}: {source}")]
    Config {
        /// Which part, and its files.
        what: String,
        /// rustls's reason.
        source: rustls::Error,
    },
}

/// A TLS port's configuration and who its operators are.
#[derive(Clone)]
pub struct Tls {
    config: Arc<ServerConfig>,
    operators: Vec<String>,
}

impl std::fmt::Debug for Tls {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tls")
            .field("operators", &self.operators)
            .finish_non_exhaustive()
    }
}

impl Tls {
    /// Reads `files`: TLS 1.3 only, a client certificate of the client CA
    /// required, `operators` (`"CN=…"`, `[security] operators`) commanding.
    /// Refuses a key others may read.
    pub fn load(files: &TlsFiles, operators: Vec<String>) -> Result<Self, TlsError> {
        // ring, not aws-lc-rs (a C build of minutes in CI): X25519 and P-256
        // key exchange, no post-quantum hybrid, which rustls now deprecates
        // ring for (docs/decisions/0146-openigtlink-over-tls-1-3-roles-by.md).
        #[allow(deprecated)]
        let provider = Arc::new(rustls::crypto::ring::default_provider());
        let certs = read_certs(&files.cert)?;
        let key = read_key(&files.key)?;
        let mut roots = rustls::RootCertStore::empty();
        for ca in read_certs(&files.client_ca)? {
            roots.add(ca).map_err(|source| TlsError::Config {
                what: format!("{}: not a CA certificate", files.client_ca.display()),
                source,
            })?;
        }
        let verifier =
            WebPkiClientVerifier::builder_with_provider(Arc::new(roots), provider.clone())
                .build()
                .map_err(|e| TlsError::Pem {
                    path: files.client_ca.clone(),
                    what: format!("no client CA to verify by: {e}"),
                })?;
        let config = ServerConfig::builder_with_provider(provider)
            .with_protocol_versions(&[&rustls::version::TLS13])
            .map_err(|source| TlsError::Config {
                what: "TLS 1.3".into(),
                source,
            })?
            .with_client_cert_verifier(verifier)
            .with_single_cert(certs, key)
            .map_err(|source| TlsError::Config {
                what: format!(
                    "{} and {}: the key is not the certificate's, or neither is usable",
                    files.cert.display(),
                    files.key.display()
                ),
                source,
            })?;
        Ok(Self {
            config: Arc::new(config),
            operators,
        })
    }

    /// Whether any operator is named: without one, every client is a viewer.
    pub fn has_operators(&self) -> bool {
        !self.operators.is_empty()
    }

    /// A new connection's server side, before its handshake.
    pub fn accept(&self) -> Result<ServerConnection, rustls::Error> {
        ServerConnection::new(self.config.clone())
    }

    /// The role and the subject (`CN=…`) of a client whose handshake is
    /// done. A certificate whose subject names no common name is a viewer.
    pub fn role_of(&self, connection: &ServerConnection) -> (Role, String) {
        let common_name = connection
            .peer_certificates()
            .and_then(|chain| chain.first())
            .and_then(|der| common_name(der));
        match common_name {
            Some(cn) if self.is_operator(&cn) => (Role::Operator, format!("CN={cn}")),
            Some(cn) => (Role::Viewer, format!("CN={cn}")),
            None => (Role::Viewer, "no CN".to_string()),
        }
    }

    /// Whether a certificate whose subject's common name is `common_name`
    /// is an operator's: named exactly (case and all), never by pattern.
    fn is_operator(&self, common_name: &str) -> bool {
        self.operators
            .iter()
            .any(|entry| entry.strip_prefix("CN=") == Some(common_name))
    }
}

/// The first common name of a certificate's subject.
fn common_name(der: &CertificateDer<'_>) -> Option<String> {
    let (_, cert) = x509_parser::parse_x509_certificate(der.as_ref()).ok()?;
    let cn = cert.subject().iter_common_name().next()?;
    cn.as_str().ok().map(str::to_string)
}

fn read_certs(path: &Path) -> Result<Vec<CertificateDer<'static>>, TlsError> {
    let pem = |what: String| TlsError::Pem {
        path: path.to_path_buf(),
        what,
    };
    let certs = CertificateDer::pem_file_iter(path)
        .map_err(|e| pem(format!("cannot read: {e}")))?
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| pem(format!("not PEM certificates: {e}")))?;
    if certs.is_empty() {
        return Err(pem("no certificate in it".into()));
    }
    Ok(certs)
}

fn read_key(path: &Path) -> Result<PrivateKeyDer<'static>, TlsError> {
    let mode = std::fs::metadata(path)
        .map_err(|source| TlsError::Read {
            path: path.to_path_buf(),
            source,
        })?
        .permissions()
        .mode();
    if mode & 0o077 != 0 {
        return Err(TlsError::KeyMode {
            path: path.to_path_buf(),
            mode: mode & 0o777,
        });
    }
    PrivateKeyDer::from_pem_file(path).map_err(|e| TlsError::Pem {
        path: path.to_path_buf(),
        what: format!("not a PEM private key: {e}"),
    })
}

/// Why a client's TLS failed, as the close counts name it: what a flood of
/// strangers or a misconfigured station shows.
pub fn refusal(e: &rustls::Error) -> &'static str {
    match e {
        rustls::Error::NoCertificatesPresented => "tls_no_certificate",
        // Not signed by the client CA: another CA's (of another name, or of
        // the same name, whose signature then does not verify).
        rustls::Error::InvalidCertificate(
            CertificateError::UnknownIssuer | CertificateError::BadSignature,
        ) => "tls_unknown_ca",
        rustls::Error::InvalidCertificate(
            CertificateError::Expired
            | CertificateError::ExpiredContext { .. }
            | CertificateError::NotValidYet
            | CertificateError::NotValidYetContext { .. },
        ) => "tls_certificate_out_of_date",
        rustls::Error::InvalidCertificate(_) => "tls_bad_certificate",
        // OpenIGTLink's first bytes (its header version, 0x0001) are no TLS
        // record: a client that speaks plaintext to a TLS port.
        rustls::Error::InvalidMessage(_) => "tls_not_tls",
        rustls::Error::PeerIncompatible(_) => "tls_incompatible",
        rustls::Error::AlertReceived(_) => "tls_alert_received",
        _ => "tls_error",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tls(operators: &[&str]) -> Tls {
        let config = ServerConfig::builder_with_provider(Arc::new({
            #[allow(deprecated)]
            rustls::crypto::ring::default_provider()
        }))
        .with_protocol_versions(&[&rustls::version::TLS13])
        .unwrap()
        .with_no_client_auth()
        .with_cert_resolver(Arc::new(rustls::server::ResolvesServerCertUsingSni::new()));
        Tls {
            config: Arc::new(config),
            operators: operators.iter().map(|o| o.to_string()).collect(),
        }
    }

    #[test]
    fn an_operator_is_named_by_the_exact_common_name() {
        let t = tls(&["CN=Dr. Tuncali", "CN=Console 2"]);
        assert!(t.is_operator("Dr. Tuncali") && t.is_operator("Console 2"));
        assert!(!t.is_operator("dr. tuncali") && !t.is_operator("Console"));
        assert!(!tls(&[]).is_operator("Dr. Tuncali") && !tls(&[]).has_operators());
    }

    #[test]
    fn each_refusal_is_named() {
        use rustls::Error as E;
        for (e, named) in [
            (E::NoCertificatesPresented, "tls_no_certificate"),
            (
                E::InvalidCertificate(CertificateError::UnknownIssuer),
                "tls_unknown_ca",
            ),
            (
                E::InvalidCertificate(CertificateError::BadSignature),
                "tls_unknown_ca",
            ),
            (
                E::InvalidCertificate(CertificateError::Expired),
                "tls_certificate_out_of_date",
            ),
            (
                E::InvalidCertificate(CertificateError::Revoked),
                "tls_bad_certificate",
            ),
        ] {
            assert_eq!(refusal(&e), named, "{e}");
        }
    }
}
