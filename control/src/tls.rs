//! The Zenoh configuration of a session (a file, as Zenoh's own tools take it, or plain TCP for
//! local mode) and a check, before a worker joins, that its TLS credentials are the run's: that
//! they read, that the run's CA signed its certificate, and that the coordinator accepts them
//! and shows a certificate of that CA. Zenoh itself only logs why a TLS link failed and retries;
//! this check turns a wrong certificate into an error at start-up that says which one is wrong.

use std::io::Read as _;
use std::net::{TcpStream, ToSocketAddrs};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use rustls::pki_types::pem::PemObject as _;
use rustls::pki_types::{CertificateDer, PrivateKeyDer, ServerName, UnixTime};

use crate::ZenohError;

/// The environment variable that names a Zenoh configuration file, as in Zenoh's own tools.
pub const CONFIG_ENV: &str = zenoh::Config::DEFAULT_CONFIG_PATH_ENV;

/// The Zenoh configuration of a session: the file `file` (else the one `ZENOH_CONFIG` names) with
/// `listen` / `connect`, where given, replacing its endpoints; without a file, plain TCP on the
/// given endpoints ([`crate::zenoh_config`]).
pub fn load_config(
    file: Option<&Path>,
    listen: &[String],
    connect: &[String],
) -> Result<zenoh::Config, ZenohError> {
    let from_env = std::env::var_os(CONFIG_ENV).filter(|v| !v.is_empty()).map(PathBuf::from);
    let Some(path) = file.map(Path::to_owned).or(from_env) else {
        return crate::zenoh_config(listen, connect);
    };
    let mut c = zenoh::Config::from_file(&path)
        .map_err(|e| ZenohError { message: format!("configuration {}: {e}", path.display()) })?;
    resolve_tls_files(&mut c, &path)?;
    let json = |v: &[String]| serde_json::to_string(v).expect("strings serialize");
    if !listen.is_empty() {
        c.insert_json5("listen/endpoints", &json(listen)).map_err(ZenohError::of)?;
    }
    if !connect.is_empty() {
        c.insert_json5("connect/endpoints", &json(connect)).map_err(ZenohError::of)?;
    }
    Ok(c)
}

/// The TLS files a Zenoh configuration names.
const TLS_FILE_KEYS: [&str; 5] = [
    "root_ca_certificate",
    "listen_certificate",
    "listen_private_key",
    "connect_certificate",
    "connect_private_key",
];

/// Makes the TLS file names of the configuration read from `path` that are relative (as
/// `hugs secrets init` writes them) relative to that file's folder, so that the folder of
/// credentials works wherever it is mounted.
fn resolve_tls_files(c: &mut zenoh::Config, path: &Path) -> Result<(), ZenohError> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let dir = std::path::absolute(dir).unwrap_or_else(|_| dir.to_owned());
    for name in TLS_FILE_KEYS {
        let key = format!("transport/link/tls/{name}");
        let Ok(text) = c.get_json(&key) else { continue };
        let Ok(Some(file)) = serde_json::from_str::<Option<String>>(&text) else { continue };
        if Path::new(&file).is_relative() {
            let joined = dir.join(&file).display().to_string();
            c.insert_json5(&key, &serde_json::to_string(&joined).expect("a string serializes"))
                .map_err(ZenohError::of)?;
        }
    }
    Ok(())
}

/// The endpoints a configuration listens on (`listen`) or connects to (`connect`).
pub fn endpoints(config: &zenoh::Config, which: &str) -> Vec<String> {
    let text = config.get_json(&format!("{which}/endpoints")).unwrap_or_default();
    // A mode-dependent value is an object of lists; a plain one a list.
    match serde_json::from_str::<serde_json::Value>(&text) {
        Ok(serde_json::Value::Array(v)) => v.iter().filter_map(|e| e.as_str().map(str::to_string)).collect(),
        Ok(serde_json::Value::Object(m)) => m
            .values()
            .filter_map(|v| v.as_array())
            .flatten()
            .filter_map(|e| e.as_str().map(str::to_string))
            .collect(),
        _ => Vec::new(),
    }
}

/// Whether every endpoint of the configuration is TLS (none is plain TCP or another transport).
pub fn all_tls(config: &zenoh::Config) -> bool {
    let all: Vec<String> =
        endpoints(config, "listen").into_iter().chain(endpoints(config, "connect")).collect();
    !all.is_empty() && all.iter().all(|e| e.starts_with("tls/"))
}

/// What the TLS check found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TlsCheck {
    /// The configuration connects to no TLS endpoint: nothing to check.
    NotTls,
    /// A coordinator took the credentials.
    Accepted,
    /// No coordinator listens yet (the worker waits for one).
    Unreachable(String),
}

/// A worker's TLS credentials are wrong; the message says which and why.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// A file the configuration names cannot be read or holds no certificate or key.
    #[error("TLS setting `{setting}` ({path}): {message}")]
    File {
        /// The configuration key.
        setting: &'static str,
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// The worker's own certificate is not one the run's CA signed (or not for a client).
    #[error(
        "this worker's certificate {cert} is not valid under the CA {ca}: {message}; use the worker.pem and ca.pem of one `hugs secrets init`"
    )]
    OwnCertificate {
        /// The certificate.
        cert: String,
        /// The CA.
        ca: String,
        /// rustls's reason.
        message: String,
    },
    /// The coordinator's certificate is not valid under the worker's CA (another run's
    /// credentials, or a host name the certificate does not name).
    #[error(
        "the coordinator at {endpoint} shows a certificate that is not valid under this worker's CA {ca}: {message}; give the worker the ca.pem of the coordinator's `hugs secrets init`, and reach the coordinator by a name its certificate holds (`hugs secrets init --host`)"
    )]
    CoordinatorCertificate {
        /// The endpoint.
        endpoint: String,
        /// The CA.
        ca: String,
        /// rustls's reason.
        message: String,
    },
    /// What listens at the endpoint does not speak TLS (a coordinator without the TLS
    /// configuration), or the handshake failed otherwise.
    #[error(
        "the TLS handshake with the coordinator at {endpoint} failed ({message}): is it started with the coordinator.json5 of `hugs secrets init`?"
    )]
    Handshake {
        /// The endpoint.
        endpoint: String,
        /// rustls's reason.
        message: String,
    },
    /// The coordinator refused the worker's certificate.
    #[error(
        "the coordinator at {endpoint} refused this worker's certificate {cert} ({message}): it was not signed by the coordinator's CA; use the worker files of the coordinator's `hugs secrets init`"
    )]
    Refused {
        /// The endpoint.
        endpoint: String,
        /// The certificate.
        cert: String,
        /// What the coordinator said.
        message: String,
    },
}

fn setting(config: &zenoh::Config, name: &'static str) -> Option<String> {
    let text = config.get_json(&format!("transport/link/tls/{name}")).ok()?;
    serde_json::from_str::<Option<String>>(&text).ok().flatten()
}

fn file_err<'a>(setting: &'static str, path: &'a str) -> impl Fn(String) -> TlsError + 'a {
    move |message| TlsError::File { setting, path: path.to_string(), message }
}

fn rustls_reason(e: &std::io::Error) -> Option<&rustls::Error> {
    e.get_ref().and_then(|inner| inner.downcast_ref::<rustls::Error>())
}

/// Checks the TLS credentials of a worker's configuration against the coordinator it connects to
/// (see the module's documentation). One TLS handshake per endpoint, bounded by a few seconds.
pub fn check_worker_tls(config: &zenoh::Config) -> Result<TlsCheck, TlsError> {
    let endpoints: Vec<String> =
        endpoints(config, "connect").into_iter().filter(|e| e.starts_with("tls/")).collect();
    if endpoints.is_empty() {
        return Ok(TlsCheck::NotTls);
    }
    let need = |name: &'static str| {
        setting(config, name).ok_or_else(|| TlsError::File {
            setting: name,
            path: "-".into(),
            message: "not set: a worker on TLS needs root_ca_certificate, connect_certificate and connect_private_key (`hugs secrets init` writes them)".into(),
        })
    };
    let (ca_path, cert_path, key_path) =
        (need("root_ca_certificate")?, need("connect_certificate")?, need("connect_private_key")?);
    let certs = |setting: &'static str, path: &str| -> Result<Vec<CertificateDer<'static>>, TlsError> {
        let err = file_err(setting, path);
        let v = CertificateDer::pem_file_iter(path)
            .map_err(|e| err(e.to_string()))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| err(e.to_string()))?;
        if v.is_empty() { Err(err("holds no PEM certificate".into())) } else { Ok(v) }
    };
    let ca = certs("root_ca_certificate", &ca_path)?;
    let chain = certs("connect_certificate", &cert_path)?;
    let key = PrivateKeyDer::from_pem_file(&key_path)
        .map_err(|e| file_err("connect_private_key", &key_path)(e.to_string()))?;
    let mut roots = rustls::RootCertStore::empty();
    for c in ca {
        roots.add(c).map_err(|e| file_err("root_ca_certificate", &ca_path)(e.to_string()))?;
    }
    let roots = Arc::new(roots);
    // ring, as Zenoh's own TLS links use (this build has no other provider).
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let own =
        |message: String| TlsError::OwnCertificate { cert: cert_path.clone(), ca: ca_path.clone(), message };
    let verifier =
        rustls::server::WebPkiClientVerifier::builder_with_provider(roots.clone(), provider.clone())
            .build()
            .map_err(|e| own(e.to_string()))?;
    verifier.verify_client_cert(&chain[0], &chain[1..], UnixTime::now()).map_err(|e| own(e.to_string()))?;
    let client = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| own(e.to_string()))?
        .with_root_certificates(roots)
        .with_client_auth_cert(chain, key)
        .map_err(|e| {
            file_err("connect_private_key", &key_path)(format!("does not go with {cert_path}: {e}"))
        })?;
    let client = Arc::new(client);
    let mut last = String::new();
    for endpoint in &endpoints {
        match handshake(&client, endpoint) {
            Ok(()) => return Ok(TlsCheck::Accepted),
            Err(Handshake::Unreachable(why)) => last = format!("{endpoint}: {why}"),
            Err(Handshake::TheirCertificate(message)) => {
                return Err(TlsError::CoordinatorCertificate {
                    endpoint: endpoint.clone(),
                    ca: ca_path,
                    message,
                });
            }
            Err(Handshake::Refused(message)) => {
                return Err(TlsError::Refused { endpoint: endpoint.clone(), cert: cert_path, message });
            }
            Err(Handshake::Failed(message)) => {
                return Err(TlsError::Handshake { endpoint: endpoint.clone(), message });
            }
        }
    }
    Ok(TlsCheck::Unreachable(last))
}

enum Handshake {
    Unreachable(String),
    TheirCertificate(String),
    Refused(String),
    Failed(String),
}

fn handshake(client: &Arc<rustls::ClientConfig>, endpoint: &str) -> Result<(), Handshake> {
    let address = endpoint.trim_start_matches("tls/").split(['#', '?']).next().unwrap_or_default();
    let host = address.rsplit_once(':').map(|(h, _)| h.trim_start_matches('[').trim_end_matches(']'));
    let host = host.ok_or_else(|| Handshake::Unreachable(format!("`{address}` is not host:port")))?;
    let name = ServerName::try_from(host.to_string())
        .map_err(|e| Handshake::Unreachable(format!("`{host}` is not a host name: {e}")))?;
    let addr = address
        .to_socket_addrs()
        .map_err(|e| Handshake::Unreachable(e.to_string()))?
        .next()
        .ok_or_else(|| Handshake::Unreachable(format!("`{address}` resolves to no address")))?;
    let mut sock = TcpStream::connect_timeout(&addr, Duration::from_secs(3))
        .map_err(|e| Handshake::Unreachable(e.to_string()))?;
    let _ = sock.set_read_timeout(Some(Duration::from_secs(3)));
    let _ = sock.set_write_timeout(Some(Duration::from_secs(3)));
    let mut conn = rustls::ClientConnection::new(client.clone(), name)
        .map_err(|e| Handshake::Unreachable(e.to_string()))?;
    let classify = |e: std::io::Error| match rustls_reason(&e) {
        Some(rustls::Error::InvalidCertificate(c)) => Handshake::TheirCertificate(format!("{c:?}")),
        Some(rustls::Error::AlertReceived(a)) => Handshake::Refused(format!("TLS alert {a:?}")),
        Some(other) => Handshake::Failed(other.to_string()),
        None => Handshake::Unreachable(e.to_string()),
    };
    while conn.is_handshaking() {
        conn.complete_io(&mut sock).map_err(|e| match e.kind() {
            // Something listens there but answers no TLS.
            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut => {
                Handshake::Failed("no TLS answer within 3 s".into())
            }
            _ => classify(e),
        })?;
    }
    // Under TLS 1.3 the server judges the client's certificate after the client's last
    // handshake message: a refusal arrives as an alert on the first read. A coordinator that
    // took the certificate waits for Zenoh's first message and sends nothing.
    let _ = sock.set_read_timeout(Some(Duration::from_millis(750)));
    let mut byte = [0u8; 1];
    match rustls::Stream::new(&mut conn, &mut sock).read(&mut byte) {
        Ok(0) => Err(Handshake::Refused("it closed the connection after the handshake".into())),
        Ok(_) => Ok(()),
        Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => Ok(()),
        Err(e) => Err(classify(e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_of_credentials_works_wherever_it_is_mounted() {
        let root = tempfile::tempdir().expect("tempdir");
        let first = root.path().join("made-here");
        let spec =
            crate::secrets::SecretsSpec { run_id: "r1".into(), hosts: vec!["127.0.0.1".into()], port: 7447 };
        crate::secrets::init(&first, &spec).expect("init");
        let mounted = root.path().join("mounted/elsewhere");
        std::fs::create_dir_all(mounted.parent().expect("parent")).expect("mkdir");
        std::fs::rename(&first, &mounted).expect("move");
        for (file, keys) in [
            ("worker.json5", ["root_ca_certificate", "connect_certificate", "connect_private_key"]),
            ("coordinator.json5", ["root_ca_certificate", "listen_certificate", "listen_private_key"]),
        ] {
            let c = load_config(Some(&mounted.join(file)), &[], &[]).expect("loads");
            for key in keys {
                let v: String =
                    serde_json::from_str(&c.get_json(&format!("transport/link/tls/{key}")).expect("set"))
                        .expect("a string");
                assert!(Path::new(&v).starts_with(&mounted), "{file} {key}: {v}");
                assert!(Path::new(&v).is_file(), "{file} {key}: {v} missing");
            }
        }
    }
}
