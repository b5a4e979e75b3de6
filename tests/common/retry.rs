//! A robot's side of the protocol for tests over a `zenohd` router: a client session and
//! one query under the robot's retry rule (`proto/README.md`).

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rehab_ilc::protocol::{ErrorCode, ErrorMsg, TrajectoryMsg};
use rehab_ilc::service::ZenohSettings;

/// A Zenoh client of the router at `router`.
pub fn client(router: &str) -> zenoh::Config {
    ZenohSettings {
        mode: "client".into(),
        listen: Vec::new(),
        connect: vec![router.to_string()],
        ..ZenohSettings::default()
    }
    .to_zenoh()
    .unwrap()
}

/// The `storage` and `internal` refusals robots were sent again after: when, and which.
pub type Refusals = Arc<Mutex<Vec<(Instant, ErrorCode)>>>;

/// One query with the robot's retry rule (`proto/README.md`): silence, `storage` and
/// `internal` are sent again (and recorded in `seen`); anything else is the answer.
pub async fn ask(
    session: &zenoh::Session,
    key: &str,
    payload: Option<String>,
    seen: Option<&Refusals>,
) -> Result<TrajectoryMsg, ErrorMsg> {
    let me = session.zid().to_string();
    loop {
        let mut get = session
            .get(key)
            .attachment(me.clone())
            .timeout(Duration::from_secs(2));
        if let Some(p) = &payload {
            get = get.payload(p.clone());
        }
        let replies = get.await.unwrap();
        if let Ok(reply) = replies.recv_async().await {
            match reply.result() {
                Ok(s) => return Ok(serde_json::from_slice(&s.payload().to_bytes()).unwrap()),
                Err(e) => match serde_json::from_slice::<ErrorMsg>(&e.payload().to_bytes()) {
                    Ok(e) if !matches!(e.code, ErrorCode::Storage | ErrorCode::Internal) => {
                        return Err(e)
                    }
                    Ok(e) => {
                        if let Some(seen) = seen {
                            seen.lock().unwrap().push((Instant::now(), e.code));
                        }
                    }
                    // Zenoh's own error replies (a timeout on the way): silence
                    Err(_) => eprintln!(
                        "{key}: {}",
                        String::from_utf8_lossy(&e.payload().to_bytes())
                    ),
                },
            }
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}
