//! The certificates of OpenIGTLink over TLS (`guidance certs`, design
//! §12): a CA, the robot's server certificate (its SAN the robot's host),
//! and a client certificate per operator and viewer (their CN), every key
//! EC P-256, short-lived by default. Pure: the command writes the files.

use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose, PKCS_ECDSA_P256_SHA256,
};

/// What to issue.
#[derive(Debug, Clone)]
pub struct CertsSpec {
    /// The robot's host name or address, as the clients' stunnel connects
    /// to it (the server certificate's SAN).
    pub robot_host: String,
    /// The operators' common names.
    pub operators: Vec<String>,
    /// The viewers' common names.
    pub viewers: Vec<String>,
    /// From when (Unix seconds) each certificate is valid.
    pub not_before_s: i64,
    /// For how long (days).
    pub valid_days: u32,
}

/// One certificate and its key (none for the CA's: it is not kept), in PEM,
/// named for its files (`<stem>.pem`, `<stem>.key`).
#[derive(Debug, Clone)]
pub struct Issued {
    /// The files' stem: `ca`, `robot`, or the client's common name made a
    /// file name.
    pub stem: String,
    /// The common name it carries.
    pub common_name: String,
    /// Whether it is an operator's (a client's).
    pub operator: bool,
    /// The certificate.
    pub cert_pem: String,
    /// Its private key.
    pub key_pem: Option<String>,
}

/// Why certificates could not be made.
#[derive(Debug, thiserror::Error)]
pub enum CertsError {
    /// A name that makes no certificate.
    #[error("{what} `{name}`: {why}")]
    Name {
        /// Which (`--operator`, `--viewer`, `--robot-host`).
        what: &'static str,
        /// The name given.
        name: String,
        /// What is wrong.
        why: &'static str,
    },
    /// rcgen's.
    #[error("cannot make a certificate: {0}")]
    Rcgen(#[from] rcgen::Error),
}

/// A common name given as `alice` or `CN=alice`.
fn common_name(what: &'static str, given: &str) -> Result<String, CertsError> {
    let name = given.strip_prefix("CN=").unwrap_or(given);
    if name.trim().is_empty() || name.trim() != name {
        return Err(CertsError::Name {
            what,
            name: given.into(),
            why: "empty, or starts or ends with a space",
        });
    }
    Ok(name.to_string())
}

/// A file stem for a common name: letters and digits, the rest `-`.
fn stem_of(name: &str) -> String {
    let stem: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '-'
            }
        })
        .collect();
    stem.trim_matches('-').to_string()
}

fn params(
    spec: &CertsSpec,
    common_name: &str,
    sans: Vec<String>,
) -> Result<CertificateParams, CertsError> {
    let mut p = CertificateParams::new(sans)?;
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, common_name);
    dn.push(DnType::OrganizationName, "needle-bridge");
    p.distinguished_name = dn;
    p.not_before = rcgen_time(spec.not_before_s);
    p.not_after = rcgen_time(spec.not_before_s + i64::from(spec.valid_days) * 86_400);
    Ok(p)
}

fn rcgen_time(unix_s: i64) -> time::OffsetDateTime {
    time::OffsetDateTime::from_unix_timestamp(unix_s).unwrap_or(time::OffsetDateTime::UNIX_EPOCH)
}

/// Each client's file stem, common name, and whether it is an operator,
/// every name checked.
fn clients_of(spec: &CertsSpec) -> Result<Vec<(String, String, bool)>, CertsError> {
    let mut clients: Vec<(String, String, bool)> = Vec::new();
    for (what, names, operator) in [
        ("--operator", &spec.operators, true),
        ("--viewer", &spec.viewers, false),
    ] {
        for given in names {
            let name = common_name(what, given)?;
            let stem = stem_of(&name);
            if stem.is_empty() || ["ca", "robot"].contains(&stem.as_str()) {
                return Err(CertsError::Name {
                    what,
                    name: given.clone(),
                    why: "makes no file name of its own (letters or digits, not `ca` or `robot`)",
                });
            }
            if clients.iter().any(|(s, _, _)| *s == stem) {
                return Err(CertsError::Name {
                    what,
                    name: given.clone(),
                    why: "named twice (or two names make the same file name)",
                });
            }
            clients.push((stem, name, operator));
        }
    }
    Ok(clients)
}

/// The CA, the robot's certificate, and one per client, in that order.
pub fn issue(spec: &CertsSpec) -> Result<Vec<Issued>, CertsError> {
    if spec.robot_host.trim().is_empty() {
        return Err(CertsError::Name {
            what: "--robot-host",
            name: spec.robot_host.clone(),
            why: "empty",
        });
    }
    let clients = clients_of(spec)?;

    let ca_key = KeyPair::generate_for(&PKCS_ECDSA_P256_SHA256)?;
    // A name of its own: a robot then tells another CA's certificate (of
    // another robot, or an earlier run) by its issuer.
    let ca_name = format!(
        "needle-bridge CA for {}, {}",
        spec.robot_host,
        rcgen_time(spec.not_before_s).unix_timestamp()
    );
    let mut ca = params(spec, &ca_name, Vec::new())?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca_cert = ca.self_signed(&ca_key)?;
    let issuer = Issuer::new(ca, ca_key);
    let mut issued = vec![Issued {
        stem: "ca".into(),
        common_name: ca_name,
        operator: false,
        cert_pem: ca_cert.pem(),
        key_pem: None,
    }];

    let leaf = |stem: String,
                name: String,
                operator: bool,
                sans: Vec<String>,
                usage: ExtendedKeyUsagePurpose|
     -> Result<Issued, CertsError> {
        let key = KeyPair::generate_for(&PKCS_ECDSA_P256_SHA256)?;
        let mut p = params(spec, &name, sans)?;
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        p.extended_key_usages = vec![usage];
        let cert = p.signed_by(&key, &issuer)?;
        Ok(Issued {
            stem,
            common_name: name,
            operator,
            cert_pem: cert.pem(),
            key_pem: Some(key.serialize_pem()),
        })
    };
    issued.push(leaf(
        "robot".into(),
        spec.robot_host.clone(),
        false,
        vec![spec.robot_host.clone()],
        ExtendedKeyUsagePurpose::ServerAuth,
    )?);
    for (stem, name, operator) in clients {
        issued.push(leaf(
            stem,
            name,
            operator,
            Vec::new(),
            ExtendedKeyUsagePurpose::ClientAuth,
        )?);
    }
    Ok(issued)
}

/// The stunnel client configuration for `client` on its own computer: the
/// plaintext port its OpenIGTLink software connects to on loopback, and the
/// robot's TLS port it is carried to (Debian's stunnel4).
pub fn stunnel_client_conf(
    client: &Issued,
    robot_host: &str,
    local_port: u16,
    robot_port: u16,
) -> String {
    let stem = &client.stem;
    // stunnel checks an address by checkIP, a name by checkHost.
    let check = if robot_host.parse::<std::net::IpAddr>().is_ok() {
        "checkIP"
    } else {
        "checkHost"
    };
    format!(
        "; stunnel in client mode for {cn}: 3D Slicer or PLUS connects to\n\
         ; 127.0.0.1:{local_port}, stunnel carries it over TLS 1.3 to the robot.\n\
         ; Run: stunnel {stem}.stunnel.conf (paths are relative to where it runs).\n\
         foreground = yes\n\
         [needle-bridge]\n\
         client = yes\n\
         accept = 127.0.0.1:{local_port}\n\
         connect = {robot_host}:{robot_port}\n\
         cert = {stem}.pem\n\
         key = {stem}.key\n\
         CAfile = ca.pem\n\
         verifyChain = yes\n\
         {check} = {robot_host}\n\
         sslVersion = TLSv1.3\n",
        cn = client.common_name,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> CertsSpec {
        CertsSpec {
            robot_host: "robot.local".into(),
            operators: vec!["CN=Dr. Tuncali".into()],
            viewers: vec!["slicer-2".into()],
            not_before_s: 1_800_000_000,
            valid_days: 30,
        }
    }

    #[test]
    fn a_ca_the_robot_and_each_client_are_issued_in_order_with_their_names() {
        let issued = issue(&spec()).unwrap();
        let stems: Vec<_> = issued.iter().map(|i| i.stem.as_str()).collect();
        assert_eq!(stems, ["ca", "robot", "dr--tuncali", "slicer-2"]);
        assert!(issued[0].key_pem.is_none(), "the CA's key is not kept");
        assert!(issued[1..].iter().all(|i| i.key_pem.is_some()));
        assert!(issued[2].operator && !issued[3].operator);
        let (_, robot) = x509_parser::pem::parse_x509_pem(issued[1].cert_pem.as_bytes()).unwrap();
        let robot = robot.parse_x509().unwrap();
        let cn = robot.subject().iter_common_name().next().unwrap();
        assert_eq!(cn.as_str().unwrap(), "robot.local");
        let days = (robot.validity().not_after.timestamp()
            - robot.validity().not_before.timestamp())
            / 86_400;
        assert_eq!(days, 30);
        let (_, client) = x509_parser::pem::parse_x509_pem(issued[2].cert_pem.as_bytes()).unwrap();
        let client = client.parse_x509().unwrap();
        assert_eq!(
            client.issuer().to_string(),
            robot.issuer().to_string(),
            "one CA"
        );
        assert_eq!(
            client
                .subject()
                .iter_common_name()
                .next()
                .unwrap()
                .as_str()
                .unwrap(),
            "Dr. Tuncali"
        );
    }

    #[test]
    fn names_that_make_no_certificate_are_refused_by_flag() {
        for (operators, viewers, says) in [
            (vec![" x".to_string()], vec![], "--operator ` x`"),
            (
                vec!["CN=a".into()],
                vec!["a".into()],
                "--viewer `a`: named twice",
            ),
            (
                vec![],
                vec!["CA".into()],
                "--viewer `CA`: makes no file name",
            ),
        ] {
            let e = issue(&CertsSpec {
                operators,
                viewers,
                ..spec()
            })
            .unwrap_err()
            .to_string();
            assert!(e.starts_with(says), "{e}");
        }
    }
}
