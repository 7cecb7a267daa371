//! A run's credentials (`hugs secrets init`): a private CA, a certificate for the coordinator and
//! one for the workers, and the Zenoh configuration files that use them. The coordinator listens
//! on TLS and accepts only peers whose certificate the run's CA signed (mutual TLS); its
//! access-control rules let the worker certificate (common name [`WORKER_CN`]) query the run's
//! control keys and hold a liveliness token under `hugs/<run>/workers/`, and nothing else.

use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DnType, ExtendedKeyUsagePurpose, IsCa, KeyPair,
    KeyUsagePurpose,
};

/// Common name of the coordinator's certificate.
pub const COORDINATOR_CN: &str = "hugs-coordinator";

/// Common name of the workers' certificate; the coordinator's access-control rules name it.
pub const WORKER_CN: &str = "hugs-worker";

/// The control keys a worker queries (see [`crate::key`]).
pub const WORKER_KINDS: [&str; 6] = ["claim", "commit", "heartbeat", "release", "status", "info"];

/// What `hugs secrets init` needs to know.
#[derive(Clone, Debug)]
pub struct SecretsSpec {
    /// Run id: the access-control rules allow only its keys.
    pub run_id: String,
    /// Names and addresses the workers reach the coordinator by (its certificate's subject
    /// alternative names), e.g. `coord01`, `10.0.0.1`.
    pub hosts: Vec<String>,
    /// Port the coordinator listens on.
    pub port: u16,
}

/// Files `init` wrote.
#[derive(Clone, Debug)]
pub struct Written {
    /// The coordinator's Zenoh configuration.
    pub coordinator: PathBuf,
    /// The workers' Zenoh configuration.
    pub worker: PathBuf,
    /// Every file, in the order written.
    pub files: Vec<PathBuf>,
}

/// Why the credentials could not be written.
#[derive(Debug, thiserror::Error)]
pub enum SecretsError {
    /// A certificate could not be made (a host name that is not a DNS name or an address).
    #[error("cannot make the certificates: {0}")]
    Certificate(#[from] rcgen::Error),
    /// A file could not be written.
    #[error("{path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The folder already holds credentials; overwriting them would lock out the running workers.
    #[error(
        "{0} already exists; remove it first or choose another --out (new credentials lock out the workers of the old ones)"
    )]
    Exists(PathBuf),
    /// The spec makes no sense.
    #[error("{0}")]
    Spec(String),
}

fn write(path: &Path, text: &str, private: bool) -> Result<(), SecretsError> {
    use std::io::Write as _;
    use std::os::unix::fs::OpenOptionsExt as _;
    let err = |source| SecretsError::Write { path: path.to_owned(), source };
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(if private { 0o600 } else { 0o644 })
        .open(path)
        .map_err(err)?;
    f.write_all(text.as_bytes()).map_err(err)?;
    f.sync_all().map_err(err)
}

fn leaf(
    cn: &str,
    hosts: Vec<String>,
    issuer: &CertifiedIssuer<'_, KeyPair>,
) -> Result<(String, String), SecretsError> {
    let key = KeyPair::generate()?;
    let mut p = CertificateParams::new(hosts)?;
    p.distinguished_name.push(DnType::CommonName, cn);
    p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    p.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
    let cert = p.signed_by(&key, issuer)?;
    Ok((cert.pem(), key.serialize_pem()))
}

/// Writes the run's credentials and Zenoh configurations into `dir` (created; it must not hold
/// them already): `ca.pem`, `coordinator.pem` + `.key`, `worker.pem` + `.key` and
/// `coordinator.json5` / `worker.json5`, which name the files by their absolute paths (a cluster
/// shares `dir` at the same path, as it shares the run directory). Keys are readable by their
/// owner only; the CA's key is not kept, so no one can add a certificate to the run later.
pub fn init(dir: &Path, spec: &SecretsSpec) -> Result<Written, SecretsError> {
    crate::check_run_id(&spec.run_id).map_err(SecretsError::Spec)?;
    if spec.hosts.is_empty() {
        return Err(SecretsError::Spec(
            "name at least one --host the workers reach the coordinator by".into(),
        ));
    }
    std::fs::create_dir_all(dir).map_err(|source| SecretsError::Write { path: dir.to_owned(), source })?;
    let dir =
        std::fs::canonicalize(dir).map_err(|source| SecretsError::Write { path: dir.to_owned(), source })?;
    for name in ["ca.pem", "coordinator.json5", "worker.json5"] {
        if dir.join(name).exists() {
            return Err(SecretsError::Exists(dir.join(name)));
        }
    }
    let mut ca = CertificateParams::new(Vec::<String>::new())?;
    ca.distinguished_name.push(DnType::CommonName, format!("hugs run {} CA", spec.run_id));
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let issuer = CertifiedIssuer::self_signed(ca, KeyPair::generate()?)?;
    let (coord_pem, coord_key) = leaf(COORDINATOR_CN, spec.hosts.clone(), &issuer)?;
    let (worker_pem, worker_key) = leaf(WORKER_CN, Vec::new(), &issuer)?;
    let path = |name: &str| dir.join(name);
    let mut files = Vec::new();
    for (name, text, private) in [
        ("ca.pem", issuer.pem(), false),
        ("coordinator.pem", coord_pem, false),
        ("coordinator.key", coord_key, true),
        ("worker.pem", worker_pem, false),
        ("worker.key", worker_key, true),
        ("coordinator.json5", coordinator_config(&dir, spec), true),
        ("worker.json5", worker_config(&dir, spec), true),
    ] {
        write(&path(name), &text, private)?;
        files.push(path(name));
    }
    Ok(Written { coordinator: path("coordinator.json5"), worker: path("worker.json5"), files })
}

fn quoted(p: &Path) -> String {
    serde_json::to_string(&p.display().to_string()).expect("a string serializes")
}

fn coordinator_config(dir: &Path, spec: &SecretsSpec) -> String {
    let run = &spec.run_id;
    let keys: Vec<String> = WORKER_KINDS.iter().map(|k| format!("\"{}\"", crate::key(run, k))).collect();
    let keys = keys.join(", ");
    format!(
        r#"// The coordinator of run `{run}`: mutual TLS with the run's CA, and access control that
// lets the worker certificate (CN {WORKER_CN}) do only what a worker does. Written by
// `hugs secrets init`; use it with `hugs coordinator --zenoh-config {coord}`.
// hugs reads the file names below relative to this file's folder: mount the folder anywhere.
{{
  mode: "peer",
  listen: {{ endpoints: ["tls/0.0.0.0:{port}"] }},
  scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
  transport: {{
    link: {{
      tls: {{
        root_ca_certificate: {ca},
        listen_certificate: {cert},
        listen_private_key: {key},
        enable_mtls: true,
      }},
      // Control messages are small (the server refuses any over 16 KiB, saying so): nothing
      // over 2 MiB is even reassembled.
      rx: {{ max_message_size: 2097152 }},
    }},
  }},
  access_control: {{
    enabled: true,
    default_permission: "deny",
    rules: [
      {{ id: "control-queries", messages: ["query"], flows: ["ingress"], permission: "allow",
         key_exprs: [{keys}] }},
      {{ id: "control-replies", messages: ["reply"], flows: ["egress"], permission: "allow",
         key_exprs: [{keys}] }},
      {{ id: "control-queryables", messages: ["declare_queryable"], flows: ["egress"], permission: "allow",
         key_exprs: [{keys}] }},
      {{ id: "worker-tokens", messages: ["liveliness_token"], flows: ["ingress"], permission: "allow",
         key_exprs: ["hugs/{run}/workers/*"] }},
      {{ id: "worker-token-interest", messages: ["declare_liveliness_subscriber"], flows: ["egress"],
         permission: "allow", key_exprs: ["hugs/{run}/workers/*"] }},
    ],
    subjects: [{{ id: "workers", cert_common_names: ["{WORKER_CN}"] }}],
    policies: [{{ id: "worker", subjects: ["workers"],
      rules: ["control-queries", "control-replies", "control-queryables", "worker-tokens", "worker-token-interest"] }}],
  }},
}}
"#,
        coord = dir.join("coordinator.json5").display(),
        port = spec.port,
        ca = quoted(Path::new("ca.pem")),
        cert = quoted(Path::new("coordinator.pem")),
        key = quoted(Path::new("coordinator.key")),
    )
}

fn worker_config(dir: &Path, spec: &SecretsSpec) -> String {
    let connect: Vec<String> =
        spec.hosts.iter().map(|h| format!("\"tls/{}:{}\"", bracketed(h), spec.port)).collect();
    format!(
        r#"// A worker of run `{run}`: reaches the coordinator over mutual TLS with the run's CA.
// Written by `hugs secrets init`; use it with `hugs-worker --zenoh-config {worker} --run-id {run}`
// (and `--connect tls/<host>:{port}` to reach the coordinator by another of its names).
// hugs reads the file names below relative to this file's folder: mount the folder anywhere.
{{
  mode: "peer",
  connect: {{ endpoints: [{first}] }},
  listen: {{ endpoints: [] }},
  scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
  transport: {{
    link: {{
      tls: {{
        root_ca_certificate: {ca},
        connect_certificate: {cert},
        connect_private_key: {key},
        // Zenoh sends the client certificate only with mutual TLS on.
        enable_mtls: true,
        verify_name_on_connect: true,
      }},
    }},
  }},
}}
"#,
        run = spec.run_id,
        worker = dir.join("worker.json5").display(),
        port = spec.port,
        first = connect[0],
        ca = quoted(Path::new("ca.pem")),
        cert = quoted(Path::new("worker.pem")),
        key = quoted(Path::new("worker.key")),
    )
}

/// An IPv6 address in brackets, as an endpoint writes it.
fn bracketed(host: &str) -> String {
    if host.contains(':') { format!("[{host}]") } else { host.to_string() }
}
