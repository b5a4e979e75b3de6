//! Certificates made at test time with `rcgen` (a clinic CA, a stranger's CA, leaves by
//! common name) and the `deploy/` Zenoh TLS configurations with a test's paths and port.

use std::path::Path;

use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, KeyPair};

/// A certificate authority.
pub struct Ca {
    pub cert: rcgen::Certificate,
    pub key: KeyPair,
}

/// A self-signed certificate authority named `name`.
pub fn ca(name: &str) -> Ca {
    let key = KeyPair::generate().unwrap();
    let mut p = CertificateParams::new(Vec::<String>::new()).unwrap();
    p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    p.distinguished_name.push(DnType::CommonName, name);
    Ca {
        cert: p.self_signed(&key).unwrap(),
        key,
    }
}

/// Writes `<dir>/<name>.pem` and `<dir>/<name>.key`: a leaf for `localhost` with common name
/// `cn`, signed by `by`.
pub fn leaf(dir: &Path, name: &str, cn: &str, by: &Ca) {
    let key = KeyPair::generate().unwrap();
    let mut p = CertificateParams::new(vec!["localhost".to_string()]).unwrap();
    p.distinguished_name.push(DnType::CommonName, cn);
    let cert = p.signed_by(&key, &by.cert, &by.key).unwrap();
    std::fs::write(dir.join(format!("{name}.pem")), cert.pem()).unwrap();
    std::fs::write(dir.join(format!("{name}.key")), key.serialize_pem()).unwrap();
}

/// A clinic's certificates in `<dir>/tls`: `ca.pem` of the clinic CA, a leaf signed by it
/// for each `(file name, common name)` of `leaves`, and `rogue`, a leaf with common name
/// `robot-station-1` signed by another CA. Returns the folder.
pub fn clinic(dir: &Path, leaves: &[(&str, &str)]) -> std::path::PathBuf {
    let tls = dir.join("tls");
    std::fs::create_dir_all(&tls).unwrap();
    let clinic = ca("rehab-ilc test clinic CA");
    std::fs::write(tls.join("ca.pem"), clinic.cert.pem()).unwrap();
    for (name, cn) in leaves {
        leaf(&tls, name, cn, &clinic);
    }
    leaf(&tls, "rogue", "robot-station-1", &ca("some other CA"));
    tls
}

/// The deploy/ file `template` with the test's paths and port: certificates and keys from
/// `tls` (the robot's `robot.pem`/`robot.key` become `<robot>.pem`/`<robot>.key`), and every
/// example endpoint address on port 7447 becomes `localhost:<port>`.
pub fn deploy_config(template: &str, tls: &Path, port: u16, robot: &str) -> String {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("deploy")
            .join(template),
    )
    .unwrap();
    let here = format!("localhost:{port}");
    text.replace(
        "/etc/rehab-ilc/tls/robot.",
        &format!("{}/{robot}.", tls.display()),
    )
    .replace("/etc/rehab-ilc/tls/", &format!("{}/", tls.display()))
    .replace("zenohd.example-clinic.org:7447", &here)
    .replace("0.0.0.0:7447", &here)
    .replace("localhost:7447", &here)
}

/// Asserts that a plain-TCP Zenoh client cannot open a session to the TLS listener on `port`
/// (within 10 s).
pub async fn assert_plain_tcp_refused(port: u16) {
    let tcp = rehab_ilc::service::ZenohSettings {
        mode: "client".into(),
        listen: Vec::new(),
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..rehab_ilc::service::ZenohSettings::default()
    };
    let opened = tokio::time::timeout(
        std::time::Duration::from_secs(10),
        zenoh::open(tcp.to_zenoh().unwrap()),
    )
    .await;
    assert!(!matches!(opened, Ok(Ok(_))), "plain tcp connected");
}
