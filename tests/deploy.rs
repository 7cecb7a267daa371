//! The deployment files of `deploy/`, checked without a cluster:
//!
//! - the systemd units pass `systemd-analyze verify` (the worker template as an instance), with
//!   their `ExecStart=` pointed at the built binaries in a temporary copy;
//! - the Kubernetes manifests parse as YAML, hold the expected kinds and agree with each other:
//!   the run volume, the ports (containerPort, the Service's port and targetPort, the
//!   coordinator's `--listen`, the workers' `--connect` to the Service's name), every path
//!   argument under one of its container's volume mounts, and the Secret's keys the files that
//!   `hugs secrets init` writes;
//! - every command line of the units and the manifests is one the binaries accept: it runs with
//!   `--help` appended and exits 0 (clap refuses an unknown or misplaced flag, or a bad value,
//!   before it gets to `--help`; the last test shows that it does).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

use hugs_e2e::bin;
use yaml_rust2::{Yaml, YamlLoader};

/// Where the units and the manifests expect the binaries (a checkout built in /opt/hugs).
const INSTALLED: &str = "/opt/hugs/target/release/";

/// The run id and instance of the examples.
const RUN: &str = "r1";

fn deploy(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy").join(rel)
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

// ---------------------------------------------------------------------------------------------
// Command lines

/// Runs `argv` (its program one of the installed binaries) with `--help` appended; returns
/// whether it exited 0, and its stderr.
fn accepts(argv: &[String]) -> (bool, String) {
    let program = argv.first().expect("a command line has a program");
    let name = program
        .strip_prefix(INSTALLED)
        .unwrap_or_else(|| panic!("{program} is not one of the binaries under {INSTALLED}"));
    let out = Command::new(bin(name)).args(&argv[1..]).arg("--help").output().expect("the binary runs");
    (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
}

fn assert_accepted(argv: &[String], whose: &str) {
    let (ok, stderr) = accepts(argv);
    assert!(ok, "{whose}: the binary refuses {argv:?}:\n{stderr}");
}

/// The value of `--flag`, given as `--flag=value` or `--flag value`.
fn flag<'a>(argv: &'a [String], name: &str) -> Option<&'a str> {
    let eq = format!("{name}=");
    argv.iter().enumerate().find_map(|(i, a)| {
        a.strip_prefix(&eq).or_else(|| (a == name).then(|| argv.get(i + 1).map(String::as_str)).flatten())
    })
}

/// The absolute paths among the arguments (not the program): words that start with `/`, and
/// values `--flag=/…`.
fn path_args(argv: &[String]) -> Vec<String> {
    argv.iter()
        .skip(1)
        .map(|a| match a.split_once('=') {
            Some((f, v)) if f.starts_with("--") => v,
            _ => a.as_str(),
        })
        .filter(|a| a.starts_with('/'))
        .map(str::to_string)
        .collect()
}

/// The port of a Zenoh endpoint `proto/host:port`, and its host.
fn endpoint(e: &str) -> (String, u16) {
    let (_, addr) = e.split_once('/').unwrap_or_else(|| panic!("{e}: not proto/host:port"));
    let (host, port) = addr.rsplit_once(':').unwrap_or_else(|| panic!("{e}: no port"));
    (host.to_string(), port.parse().unwrap_or_else(|_| panic!("{e}: port is not a number")))
}

/// The files `hugs secrets init` writes, by name, with the text of `worker.json5`.
fn secrets_init(hosts: &[&str], port: u16) -> (BTreeSet<String>, String) {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("secrets");
    let mut cmd = Command::new(bin("hugs"));
    cmd.args(["secrets", "init", "--out"]).arg(&out).args(["--run-id", RUN, "--port", &port.to_string()]);
    for h in hosts {
        cmd.args(["--host", h]);
    }
    let o = cmd.output().expect("hugs runs");
    assert!(o.status.success(), "hugs secrets init failed:\n{}", String::from_utf8_lossy(&o.stderr));
    let names = std::fs::read_dir(&out)
        .expect("the secrets folder")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    (names, read(&out.join("worker.json5")))
}

// ---------------------------------------------------------------------------------------------
// systemd

/// A unit file: section → key → values, in order; continuation lines joined.
type Unit = BTreeMap<String, BTreeMap<String, Vec<String>>>;

fn parse_unit(text: &str) -> Unit {
    let mut unit = Unit::new();
    let mut section = String::new();
    let mut pending = String::new();
    for raw in text.lines() {
        let line = raw.trim();
        if pending.is_empty() && (line.is_empty() || line.starts_with('#') || line.starts_with(';')) {
            continue;
        }
        if let Some(cont) = line.strip_suffix('\\') {
            pending.push_str(cont);
            pending.push(' ');
            continue;
        }
        let line = std::mem::take(&mut pending) + line;
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            section = name.to_string();
            continue;
        }
        let (k, v) = line.split_once('=').unwrap_or_else(|| panic!("not key=value: {line}"));
        unit.entry(section.clone()).or_default().entry(k.trim().into()).or_default().push(v.trim().into());
    }
    unit
}

fn one<'a>(unit: &'a Unit, section: &str, key: &str) -> &'a str {
    match unit.get(section).and_then(|s| s.get(key)).map(Vec::as_slice) {
        Some([v]) => v,
        other => panic!("[{section}] {key}= given {other:?}, not once"),
    }
}

/// An environment file: KEY=value lines.
fn parse_env(text: &str) -> BTreeMap<String, String> {
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| {
            let (k, v) = l.split_once('=').unwrap_or_else(|| panic!("not KEY=value: {l}"));
            (k.to_string(), v.to_string())
        })
        .collect()
}

/// `ExecStart=` as systemd runs it: specifiers (`%i`, `%%`) and variables replaced, `${VAR}`
/// inside a word, `$VAR` as a whole word split at white space. A variable `env` lacks fails.
fn exec_argv(unit: &Unit, env: &BTreeMap<String, String>, instance: &str) -> Vec<String> {
    let line = one(unit, "Service", "ExecStart").trim_start_matches(['-', '@', ':', '+', '!']);
    let var = |name: &str| -> &str {
        env.get(name).unwrap_or_else(|| panic!("ExecStart= uses ${name}, which the example .env lacks"))
    };
    let mut argv = Vec::new();
    for word in line.split_whitespace() {
        let word = word.replace("%i", instance).replace("%%", "%");
        assert!(!word.contains('%'), "specifier in {word}: extend the test");
        if let Some(name) =
            word.strip_prefix('$').filter(|n| n.chars().all(|c| c.is_alphanumeric() || c == '_'))
        {
            argv.extend(var(name).split_whitespace().map(str::to_string));
            continue;
        }
        let mut out = String::new();
        let mut rest = word.as_str();
        while let Some(start) = rest.find("${") {
            let end = rest[start..].find('}').expect("closed ${") + start;
            out.push_str(&rest[..start]);
            out.push_str(var(&rest[start + 2..end]));
            rest = &rest[end + 1..];
        }
        out.push_str(rest);
        assert!(!out.contains('$') && !out.contains('"') && !out.contains('\''), "{out}: extend the test");
        argv.push(out);
    }
    argv
}

const UNITS: [&str; 2] = ["hugs-coordinator.service", "hugs-worker@.service"];

fn unit(name: &str) -> Unit {
    parse_unit(&read(&deploy("systemd").join(name)))
}

fn example_env() -> BTreeMap<String, String> {
    parse_env(&read(&deploy("systemd/example.env")))
}

/// `systemd-analyze verify` on copies of the units in `dir` (written by the caller), the worker
/// template as the instance `hugs-worker@r1`; returns its exit status and the lines of its output
/// that name these units or files.
fn verify_units(analyze: &Path, dir: &Path) -> (bool, Vec<String>) {
    let out = Command::new(analyze)
        .args(["verify", "--man=no"])
        .arg(dir.join("hugs-coordinator.service"))
        .arg(dir.join(format!("hugs-worker@{RUN}.service")))
        .output()
        .expect("systemd-analyze runs");
    let text = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    let ours = text
        .lines()
        .filter(|l| l.contains(&*dir.to_string_lossy()) || l.contains("hugs-"))
        .map(str::to_string)
        .collect();
    (out.status.success(), ours)
}

fn systemd_analyze() -> Option<PathBuf> {
    let found = std::env::var_os("PATH")
        .into_iter()
        .flat_map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
        .chain([PathBuf::from("/usr/bin")])
        .map(|d| d.join("systemd-analyze"))
        .find(|p| p.is_file());
    if found.is_none() {
        eprintln!(
            "\n*** SKIPPED: systemd-analyze is not installed; the systemd units were not verified ***\n"
        );
    }
    found
}

#[test]
fn systemd_units_pass_systemd_analyze_verify() {
    let Some(analyze) = systemd_analyze() else { return };
    let built = bin("hugs").parent().expect("target dir").to_path_buf();
    let dir = tempfile::tempdir().expect("tempdir");
    let copy = |edit: &dyn Fn(String) -> String| {
        for name in UNITS {
            let text =
                read(&deploy("systemd").join(name)).replace(INSTALLED, &format!("{}/", built.display()));
            std::fs::write(dir.path().join(name), edit(text)).expect("write unit");
        }
    };
    copy(&|t| t);
    let (ok, complaints) = verify_units(&analyze, dir.path());
    assert!(ok && complaints.is_empty(), "systemd-analyze verify: ok={ok}:\n{}", complaints.join("\n"));

    // The same invocation catches a misspelt setting in the template, and an ExecStart= whose
    // binary is not there (the shipped path, on a host without /opt/hugs).
    copy(&|t| t.replace("Restart=on-failure", "Restart=on-failur"));
    let (_, complaints) = verify_units(&analyze, dir.path());
    assert!(
        complaints.iter().any(|l| l.contains("hugs-worker@.service") && l.contains("on-failur")),
        "a misspelt Restart= went unnoticed: {complaints:?}"
    );
    if !Path::new(INSTALLED).exists() {
        copy(&|t| t.replace(&format!("{}/", built.display()), INSTALLED));
        let (ok, complaints) = verify_units(&analyze, dir.path());
        assert!(!ok && complaints.iter().any(|l| l.contains("not executable")), "{complaints:?}");
    }
}

#[test]
fn systemd_units_run_accepted_command_lines_with_the_example_env() {
    let env = example_env();
    let run_dir = Path::new(&env["HUGS_RUN_DIR"]);
    assert_eq!(env["HUGS_RUN_ID"], RUN);
    let (secret_files, _) = secrets_init(&["coord01"], 7447);
    for (name, sub, config) in [
        ("hugs-coordinator.service", "coordinator", "coordinator.json5"),
        ("hugs-worker@.service", "", "worker.json5"),
    ] {
        let u = unit(name);
        let argv = exec_argv(&u, &env, RUN);
        assert_accepted(&argv, name);
        assert!(sub.is_empty() || argv.get(1).map(String::as_str) == Some(sub), "{name}: {argv:?}");
        // Both exit 0 when they are done for good: restart only a failure.
        assert_eq!(one(&u, "Service", "Restart"), "on-failure", "{name}");
        let env_file = one(&u, "Service", "EnvironmentFile");
        assert!(env_file.starts_with("/etc/hugs/") && env_file.ends_with(".env"), "{name}: {env_file}");
        assert_eq!(
            env_file.contains("%i"),
            name.contains('@'),
            "{name}: the template's instance names its .env"
        );
        assert_eq!(one(&u, "Service", "NoNewPrivileges"), "yes", "{name}");
        assert_eq!(one(&u, "Service", "ProtectSystem"), "strict", "{name}");
        // The run directory is writable, and mounted first.
        for key in ["ReadWritePaths", "RequiresMountsFor"] {
            let section = if key == "ReadWritePaths" { "Service" } else { "Unit" };
            let dir = one(&u, section, key);
            assert!(
                run_dir.starts_with(dir),
                "{name}: {key}={dir} does not hold HUGS_RUN_DIR {}",
                run_dir.display()
            );
        }
        // It runs with the configuration `hugs secrets init` writes for it.
        let zc = flag(&argv, "--zenoh-config").unwrap_or_else(|| panic!("{name}: no --zenoh-config"));
        let file = Path::new(zc).file_name().expect("file name").to_string_lossy();
        assert!(file == config && secret_files.contains(&*file), "{name}: --zenoh-config {zc}");
        assert_eq!(flag(&argv, "--run-id"), Some(RUN), "{name}");
    }
}

// ---------------------------------------------------------------------------------------------
// Kubernetes

const MANIFESTS: [(&str, &[&str]); 3] = [
    ("run-volume.yaml", &["PersistentVolumeClaim"]),
    ("coordinator.yaml", &["Service", "StatefulSet"]),
    ("workers.yaml", &["Job"]),
];

/// Every document of every manifest, by kind; asserts the files and kinds are those expected.
fn manifests() -> BTreeMap<String, Yaml> {
    let dir = deploy("k8s");
    let mut files: Vec<String> = std::fs::read_dir(&dir)
        .expect("deploy/k8s")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".yaml") || n.ends_with(".yml"))
        .collect();
    files.sort();
    let mut expected: Vec<&str> = MANIFESTS.iter().map(|(f, _)| *f).collect();
    expected.sort();
    assert_eq!(files, expected, "the manifests in deploy/k8s (add a new one to this test)");
    let mut by_kind = BTreeMap::new();
    for (file, kinds) in MANIFESTS {
        let docs =
            YamlLoader::load_from_str(&read(&dir.join(file))).unwrap_or_else(|e| panic!("{file}: {e}"));
        let found: Vec<&str> = docs.iter().map(|d| d["kind"].as_str().unwrap_or("?")).collect();
        assert_eq!(found, kinds, "{file}: kinds");
        for d in docs {
            assert!(d["apiVersion"].as_str().is_some() && d["metadata"]["name"].as_str().is_some(), "{file}");
            by_kind.insert(d["kind"].as_str().expect("kind").to_string(), d);
        }
    }
    by_kind
}

fn s(y: &Yaml) -> &str {
    y.as_str().unwrap_or_else(|| panic!("not a string: {y:?}"))
}

fn list(y: &Yaml) -> &[Yaml] {
    y.as_vec().map(Vec::as_slice).unwrap_or(&[])
}

fn int(y: &Yaml) -> i64 {
    y.as_i64().unwrap_or_else(|| panic!("not an integer: {y:?}"))
}

fn pod(workload: &Yaml) -> &Yaml {
    &workload["spec"]["template"]["spec"]
}

/// The one container of a pod.
fn container(workload: &Yaml) -> &Yaml {
    match list(&pod(workload)["containers"]) {
        [c] => c,
        other => panic!("expected one container, found {}", other.len()),
    }
}

/// The sample value of an environment variable a manifest's command line names as `$(VAR)`.
fn sample(var: &str, c: &Yaml) -> String {
    let defined = list(&c["env"]).iter().find(|e| e["name"].as_str() == Some(var));
    match (var, defined) {
        // Set by the Job controller in every pod of an indexed Job.
        ("JOB_COMPLETION_INDEX", _) => "3".into(),
        (_, Some(e)) if e["valueFrom"]["fieldRef"]["fieldPath"].as_str() == Some("metadata.name") => {
            "hugs-workers-3-x7k2p".into()
        }
        (_, Some(e)) => s(&e["value"]).into(),
        (_, None) => panic!("$({var}) is not in the container's env: Kubernetes would pass it on verbatim"),
    }
}

/// Splits a `sh -c` script into its simple commands (at `||`, `&&`, `;`; a leading `exec`
/// dropped). Words are split at white space, with '…' and "…" quoting.
fn shell_commands(script: &str) -> Vec<Vec<String>> {
    let mut words = Vec::new();
    let (mut word, mut quote, mut started) = (String::new(), None, false);
    for ch in script.chars() {
        match (quote, ch) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), c) => word.push(c),
            (None, '\'' | '"') => (quote, started) = (Some(ch), true),
            (None, c) if c.is_whitespace() => {
                if started || !word.is_empty() {
                    words.push(std::mem::take(&mut word));
                }
                started = false;
            }
            (None, c) => {
                assert!(
                    !"$`|&;<>(){}\\*?".contains(c) || matches!(c, '|' | '&' | ';'),
                    "{script}: extend the test"
                );
                word.push(c);
            }
        }
    }
    assert!(quote.is_none(), "{script}: unclosed quote");
    if started || !word.is_empty() {
        words.push(word);
    }
    let mut commands = vec![Vec::new()];
    for w in words {
        if matches!(w.as_str(), "||" | "&&" | ";") {
            commands.push(Vec::new());
        } else {
            commands.last_mut().expect("a command").push(w);
        }
    }
    for c in &mut commands {
        if c.first().map(String::as_str) == Some("exec") {
            c.remove(0);
        }
        assert!(!c.is_empty(), "{script}: an empty command");
    }
    commands
}

/// A container's command lines: `command` + `args` with `$(VAR)` replaced by sample values, or
/// the simple commands of a `sh -c` script.
fn command_lines(c: &Yaml) -> Vec<Vec<String>> {
    let mut argv: Vec<String> =
        list(&c["command"]).iter().chain(list(&c["args"])).map(|a| s(a).into()).collect();
    for a in &mut argv {
        while let Some(start) = a.find("$(") {
            let end = a[start..].find(')').expect("closed $(") + start;
            let value = sample(&a[start + 2..end], c);
            a.replace_range(start..=end, &value);
        }
    }
    match argv.first().map(String::as_str) {
        None => panic!("container {} has no command", s(&c["name"])),
        Some("sh" | "/bin/sh") => {
            assert_eq!(argv.get(1).map(String::as_str), Some("-c"), "{argv:?}");
            assert_eq!(argv.len(), 3, "{argv:?}");
            shell_commands(&argv[2])
        }
        Some(_) => vec![argv],
    }
}

/// The volume of a pod by name (one of its volumes, or a StatefulSet's claim template).
fn volume<'a>(workload: &'a Yaml, name: &str) -> &'a Yaml {
    list(&pod(workload)["volumes"])
        .iter()
        .find(|v| v["name"].as_str() == Some(name))
        .or_else(|| {
            list(&workload["spec"]["volumeClaimTemplates"])
                .iter()
                .find(|t| t["metadata"]["name"].as_str() == Some(name))
        })
        .unwrap_or_else(|| panic!("no volume {name}"))
}

/// Checks a container's command lines (accepted by the binaries) and paths (under its volume
/// mounts; under a Secret's mount, one of the keys it projects); returns the command lines of
/// the binaries.
fn check_container(workload: &Yaml, c: &Yaml) -> Vec<Vec<String>> {
    let name = s(&c["name"]);
    let mounts: Vec<(&str, &Yaml)> =
        list(&c["volumeMounts"]).iter().map(|m| (s(&m["mountPath"]), m)).collect();
    let mut ours = Vec::new();
    for argv in command_lines(c) {
        for p in path_args(&argv) {
            let (dir, m) = mounts
                .iter()
                .find(|(dir, _)| Path::new(&p).starts_with(dir))
                .unwrap_or_else(|| panic!("{name}: {p} lies under none of its volume mounts {mounts:?}"));
            let v = volume(workload, s(&m["name"]));
            if !v["secret"].is_badvalue() {
                assert_eq!(m["readOnly"].as_bool(), Some(true), "{name}: mount the Secret read-only");
                let file =
                    Path::new(&p).strip_prefix(dir).expect("under the mount").to_string_lossy().into_owned();
                let items: Vec<&str> = list(&v["secret"]["items"]).iter().map(|i| s(&i["path"])).collect();
                assert!(
                    items.contains(&file.as_str()),
                    "{name}: {p} is not among the Secret's files {items:?}"
                );
            }
        }
        if argv[0].starts_with(INSTALLED) {
            assert_accepted(&argv, name);
            ours.push(argv);
        }
    }
    ours
}

#[test]
fn k8s_manifests_parse_and_agree() {
    let m = manifests();
    let (pvc, svc, sts, job) = (&m["PersistentVolumeClaim"], &m["Service"], &m["StatefulSet"], &m["Job"]);

    // The run directory: one ReadWriteMany claim, mounted by both at the same path.
    assert!(list(&pvc["spec"]["accessModes"]).iter().any(|a| a.as_str() == Some("ReadWriteMany")));
    let claim = s(&pvc["metadata"]["name"]);
    let run_mount = |w: &Yaml| -> String {
        let v = list(&pod(w)["volumes"])
            .iter()
            .find(|v| v["persistentVolumeClaim"]["claimName"].as_str() == Some(claim))
            .unwrap_or_else(|| panic!("{} does not mount the claim {claim}", s(&w["metadata"]["name"])));
        let c = container(w);
        let m =
            list(&c["volumeMounts"]).iter().find(|m| m["name"] == v["name"]).expect("the run volume mounted");
        assert_ne!(m["readOnly"].as_bool(), Some(true), "the run directory is written");
        s(&m["mountPath"]).into()
    };
    assert_eq!(run_mount(sts), run_mount(job));

    // One coordinator, behind the Service, its ledger on a volume of its own (not the shared one).
    assert_eq!(int(&sts["spec"]["replicas"]), 1);
    let c = container(sts);
    let ledger = list(&c["args"])
        .iter()
        .find_map(|a| s(a).strip_prefix("--ledger="))
        .expect("the coordinator keeps its ledger off the shared volume (--ledger)");
    let m = list(&c["volumeMounts"])
        .iter()
        .find(|m| Path::new(ledger).starts_with(s(&m["mountPath"])))
        .expect("the ledger on a mount");
    let claim = volume(sts, s(&m["name"]));
    assert_eq!(list(&claim["spec"]["accessModes"]).iter().map(s).collect::<Vec<_>>(), ["ReadWriteOnce"]);
    assert_eq!(s(&sts["spec"]["serviceName"]), s(&svc["metadata"]["name"]));
    let labels = pod_labels(sts);
    for (k, v) in svc["spec"]["selector"].as_hash().expect("a selector") {
        assert_eq!(labels.get(s(k)), Some(&s(v).to_string()), "the Service selects the coordinator's pods");
    }
    for (k, v) in sts["spec"]["selector"]["matchLabels"].as_hash().expect("matchLabels") {
        assert_eq!(labels.get(s(k)), Some(&s(v).to_string()));
    }

    // The workers: an indexed Job whose failed pods are replaced (a new pod, a new worker id).
    assert_eq!(s(&job["spec"]["completionMode"]), "Indexed");
    assert_eq!(s(&pod(job)["restartPolicy"]), "Never");
    assert!(int(&job["spec"]["completions"]) >= 1 && int(&job["spec"]["parallelism"]) >= 1);

    // Ports: containerPort = targetPort, Service port = the workers' --connect, containerPort =
    // the coordinator's --listen; the workers connect to the Service's name.
    let coord = container(sts);
    let [cport] = list(&coord["ports"]) else { panic!("the coordinator exposes one port") };
    let [sport] = list(&svc["spec"]["ports"]) else { panic!("the Service has one port") };
    let container_port = int(&cport["containerPort"]);
    match &sport["targetPort"] {
        Yaml::Integer(p) => assert_eq!(*p, container_port, "targetPort"),
        Yaml::String(n) => assert_eq!(Some(n.as_str()), cport["name"].as_str(), "targetPort names the port"),
        other => panic!("targetPort {other:?}"),
    }
    let coord_argv = &check_container(sts, coord)[0];
    let worker_argv = &check_container(job, container(job))[0];
    let listen = flag(coord_argv, "--listen").expect("the coordinator's --listen");
    assert!(listen.starts_with("tls/"), "{listen}");
    assert_eq!(i64::from(endpoint(listen).1), container_port, "--listen {listen}");
    let connect = flag(worker_argv, "--connect").expect("the workers' --connect");
    assert!(connect.starts_with("tls/"), "{connect}");
    let (host, port) = endpoint(connect);
    let service = s(&svc["metadata"]["name"]);
    assert!(
        host == service || host.starts_with(&format!("{service}.")),
        "--connect {connect}: not {service}"
    );
    assert_eq!(i64::from(port), int(&sport["port"]), "--connect {connect}");

    // The same run, and worker ids unique across restarts: the pod's name.
    assert_eq!(flag(coord_argv, "--run-id"), flag(worker_argv, "--run-id"));
    let worker_id = list(&container(job)["args"])
        .iter()
        .map(s)
        .find_map(|a| a.strip_prefix("--worker-id="))
        .expect("--worker-id");
    let var = worker_id.split("$(").nth(1).and_then(|v| v.split(')').next()).expect("$(VAR) in --worker-id");
    assert_eq!(
        sample(var, container(job)),
        "hugs-workers-3-x7k2p",
        "--worker-id {worker_id}: the pod's name"
    );

    // Every other container (the catalog's init container).
    for c in list(&pod(sts)["initContainers"]) {
        check_container(sts, c);
    }
}

fn pod_labels(w: &Yaml) -> BTreeMap<String, String> {
    w["spec"]["template"]["metadata"]["labels"]
        .as_hash()
        .expect("pod labels")
        .iter()
        .map(|(k, v)| (s(k).into(), s(v).into()))
        .collect()
}

#[test]
fn k8s_secret_holds_the_files_of_secrets_init() {
    let m = manifests();
    let (svc, sts, job) = (&m["Service"], &m["StatefulSet"], &m["Job"]);
    let secret_volumes = |w: &Yaml| -> Vec<Yaml> {
        list(&pod(w)["volumes"]).iter().filter(|v| !v["secret"].is_badvalue()).cloned().collect()
    };
    let mut names = BTreeSet::new();
    let mut keys = BTreeSet::new();
    for w in [sts, job] {
        for v in secret_volumes(w) {
            names.insert(s(&v["secret"]["secretName"]).to_string());
            for i in list(&v["secret"]["items"]) {
                assert_eq!(i["key"], i["path"], "a file keeps its name");
                keys.insert(s(&i["key"]).to_string());
            }
        }
    }
    assert_eq!(names.len(), 1, "one Secret for the run: {names:?}");
    let secret = names.pop_first().expect("a Secret");

    // The certificate names the Service, so the workers' TLS check passes; the workers'
    // configuration then connects to it on the Service's port.
    let service = s(&svc["metadata"]["name"]);
    let port = int(&svc["spec"]["ports"][0]["port"]);
    let (files, worker_json5) = secrets_init(
        &[service, &format!("{service}.hugs.svc"), &format!("{service}.hugs.svc.cluster.local")],
        u16::try_from(port).expect("a port"),
    );
    assert_eq!(keys, files, "the Secret's keys the pods mount vs the files of hugs secrets init");
    assert!(worker_json5.contains(&format!("\"tls/{service}:{port}\"")), "{worker_json5}");

    // No key is committed, and the README says how to make the Secret and the certificate.
    for (file, _) in MANIFESTS {
        let text = read(&deploy("k8s").join(file));
        assert!(
            !text.contains("PRIVATE KEY") && !text.contains("CERTIFICATE-----"),
            "{file} holds key material"
        );
    }
    let readme = read(&deploy("README.md"));
    assert!(
        readme.contains(&format!("kubectl create secret generic {secret} --from-file=")),
        "README: {secret}"
    );
    assert!(
        readme.contains(&format!("--host {service} --host {service}.")),
        "README: the --host of the Service"
    );
}

#[test]
fn help_trick_catches_a_wrong_flag() {
    let argv = |words: &[&str]| -> Vec<String> { words.iter().map(|w| w.to_string()).collect() };
    let hugs = format!("{INSTALLED}hugs");
    let worker = format!("{INSTALLED}hugs-worker");
    // Accepted: a real command line, required flags and all, stops at --help with 0.
    for ok in [
        argv(&[&hugs, "coordinator", "--out", "/x", "--run-id", "r1", "--budget=4"]),
        argv(&[&worker, "--connect=tls/h:7447", "--run-id", "r1", "--worker-id", "w-0"]),
    ] {
        assert!(accepts(&ok).0, "{ok:?} refused");
    }
    // Refused before --help: a misspelt flag, a flag of another command, a flag before its
    // subcommand, a value that does not parse.
    for bad in [
        argv(&[&hugs, "coordinator", "--out", "/x", "--conect=tls/h:7447"]),
        argv(&[&hugs, "coordinator", "--connect=tls/h:7447"]),
        argv(&[&hugs, "--run-id", "r1", "coordinator"]),
        argv(&[&hugs, "coordinator", "--budget=forty"]),
        argv(&[&worker, "--listen=tls/0.0.0.0:7447"]),
        argv(&[&worker, "--optimizers", "-2"]),
    ] {
        let (ok, stderr) = accepts(&bad);
        assert!(!ok, "{bad:?} --help exits 0: the trick does not catch it");
        assert!(stderr.contains("error"), "{bad:?}: {stderr}");
    }
}
