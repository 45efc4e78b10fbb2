//! Who may talk to a stack over Zenoh: Zenoh's own user/password authentication and access
//! control, set from `[zenoh]` (docs/REMOTE.md, "Who may connect, record and tune").
//!
//! Why Zenoh's and not ours: the engine already authenticates a link when it opens (an HMAC of a
//! nonce with the password, `auth_usrpwd`) and filters every message of an open link by its
//! authenticated user (`access_control`). A check of our own on top of the payload would be a
//! second, weaker lock on the same door.
//!
//! - **Authentication.** A process that connects presents `zenoh.user` with the password read from
//!   `zenoh.password_file`; a process that listens with `zenoh.users_file` (Zenoh's dictionary,
//!   `user:password` per line) opens a link only to a peer that presents a user and password in it.
//!   Zenoh's user/password scheme is one-way: the listener learns who connected, the connecting
//!   side does not learn who listens (mutual TLS would, and is not compiled into this build).
//! - **Access control on the bridge** ([`bridge_access_control`]), always on: by default nothing
//!   is allowed; every peer may subscribe to the instance's keys, query its `bridge/info`, watch
//!   its `bridge/alive` (and the lab's, `flexjoint/*/bridge/{info,alive}`); no peer may put or
//!   delete under the instance's keys (a forged sample never enters the bridge, and so never
//!   reaches the loggers connected to it); with remote tuning on, only the `zenoh.tuning_users`
//!   may query `bridge/param`, and only on a link the bridge authenticated (a link it opened
//!   itself, to a router, carries no user, so no tuning comes through a router); with it off,
//!   every peer's query reaches the bridge, which answers "remote tuning is off" and forwards none.
//! - Zenoh's user/password rule for a process that listens: with `zenoh.user` or
//!   `zenoh.users_file` set it accepts only peers that present a user and password of its
//!   `users_file` (none, without one); with neither set, anyone.
//! - Secrets stay out of every record: the config (which each run records, and the bridge sends to
//!   every logger) names only the files; the password is read when the session opens.

use crate::RemoteError;
use crate::keys::Keys;
use flexjoint_common::config::ZenohParams;
use std::path::Path;

/// Who opens a session: what access control it sets.
#[derive(Debug, Clone, Copy)]
pub enum Role<'a> {
    /// The bridge of an instance (its keys), with remote tuning on or off.
    Bridge {
        /// The instance's keys.
        keys: &'a Keys,
        /// `--remote-tuning`: the tuning users may query `bridge/param`.
        remote_tuning: bool,
    },
    /// A remote logger (or any other client of a bridge): authentication only.
    Client,
}

/// The password of `zenoh.user`: the first line of `zenoh.password_file` (an owner-only file).
pub fn password(p: &ZenohParams) -> Result<String, RemoteError> {
    let f = &p.password_file;
    let text = flexjoint_files::read_secret(Path::new(f))
        .map_err(|e| RemoteError::Secret { key: "zenoh.password_file", message: e.to_string() })?;
    let line = text.lines().next().unwrap_or("").trim_end_matches('\r');
    if line.is_empty() {
        return Err(RemoteError::Secret {
            key: "zenoh.password_file",
            message: format!("{f} holds no password (its first line is empty)"),
        });
    }
    Ok(line.to_owned())
}

/// The user names of Zenoh's dictionary `zenoh.users_file` (the passwords are read by Zenoh
/// itself), refusing what Zenoh would refuse only when the session opens.
pub fn dictionary_users(p: &ZenohParams) -> Result<Vec<String>, RemoteError> {
    let f = &p.users_file;
    let text = flexjoint_files::read_secret(Path::new(f))
        .map_err(|e| RemoteError::Secret { key: "zenoh.users_file", message: e.to_string() })?;
    let mut users = Vec::new();
    for (n, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let bad = |why: &str| RemoteError::Secret {
            key: "zenoh.users_file",
            message: format!("{f} line {}: {why} (one user:password per line)", n + 1),
        };
        let (user, pass) = line.split_once(':').ok_or_else(|| bad("no ':'"))?;
        if user.trim().is_empty() {
            return Err(bad("an empty user"));
        }
        if pass.trim().is_empty() {
            return Err(bad("an empty password"));
        }
        users.push(user.trim().to_owned());
    }
    if users.is_empty() {
        return Err(RemoteError::Secret { key: "zenoh.users_file", message: format!("{f} names no user") });
    }
    Ok(users)
}

/// Every message kind of Zenoh's access control.
const EVERY_MESSAGE: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

/// The bridge's Zenoh `access_control` section (module docs): deny by default; every peer may
/// observe the instance, none may put under its keys, only `tuning_users` (when `remote_tuning`)
/// may query `bridge/param`.
pub fn bridge_access_control(keys: &Keys, tuning_users: &[String], remote_tuning: bool) -> serde_json::Value {
    use serde_json::json;
    let mut rules = vec![
        json!({ "id": "observe", "permission": "allow", "flows": ["ingress", "egress"],
                "messages": EVERY_MESSAGE, "key_exprs": [keys.all()] }),
        json!({ "id": "lab", "permission": "allow", "flows": ["ingress", "egress"],
                "messages": ["query", "reply", "declare_queryable", "liveliness_token",
                             "declare_liveliness_subscriber", "liveliness_query"],
                "key_exprs": ["flexjoint/*/bridge/info", "flexjoint/*/bridge/alive"] }),
        json!({ "id": "no_samples_from_the_network", "permission": "deny", "flows": ["ingress"],
                "messages": ["put", "delete"], "key_exprs": [keys.all()] }),
    ];
    if remote_tuning {
        // Only the tuning users' changes reach the bridge. (With remote tuning off every peer's
        // query reaches it, and the bridge answers each "remote tuning is off", forwarding none.)
        rules.push(json!({ "id": "no_tuning", "permission": "deny", "flows": ["ingress"],
                           "messages": ["query"], "key_exprs": [keys.param()] }));
    }
    let mut subjects = vec![json!({ "id": "every_peer", "link_protocols": ["tcp"] })];
    let every_peer: Vec<&str> = rules.iter().filter_map(|r| r["id"].as_str()).collect();
    let mut policies = vec![json!({ "rules": every_peer, "subjects": ["every_peer"] })];
    if remote_tuning && !tuning_users.is_empty() {
        rules.push(json!({ "id": "tune", "permission": "allow", "flows": ["ingress", "egress"],
                           "messages": ["query", "reply", "declare_queryable"], "key_exprs": [keys.param()] }));
        subjects.push(json!({ "id": "tuners", "usernames": tuning_users }));
        policies.push(json!({ "rules": ["tune"], "subjects": ["tuners"] }));
    }
    json!({ "enabled": true, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies })
}

/// Set authentication and (for the bridge) access control on `c` from `p`.
pub fn apply(c: &mut zenoh::Config, p: &ZenohParams, role: Role<'_>) -> Result<(), RemoteError> {
    let set = |c: &mut zenoh::Config, key: &'static str, value: String| {
        c.insert_json5(key, &value).map_err(|e| RemoteError::Setting {
            key,
            // Never echo a password.
            value: if key.ends_with("password") { "<the password of zenoh.password_file>".into() } else { value },
            message: e.to_string(),
        })
    };
    let json = |s: &str| serde_json::to_string(s).expect("strings serialise");
    if !p.user.is_empty() {
        set(c, "transport/auth/usrpwd/user", json(&p.user))?;
        set(c, "transport/auth/usrpwd/password", json(&password(p)?))?;
    }
    if p.authenticates_peers() {
        let users = dictionary_users(p)?;
        if let Some(u) = p.tuning_users.iter().find(|u| !users.contains(u)) {
            return Err(RemoteError::Secret {
                key: "zenoh.tuning_users",
                message: format!("{u:?} is not a user of zenoh.users_file ({})", p.users_file),
            });
        }
        set(c, "transport/auth/usrpwd/dictionary_file", json(&p.users_file))?;
    }
    if let Role::Bridge { keys, remote_tuning } = role {
        if c.get_json("access_control/enabled").is_ok_and(|v| v == "true") {
            // The operator's own access control (zenoh.config_file) stays as written.
            return Ok(());
        }
        let acl = bridge_access_control(keys, &p.tuning_users, remote_tuning);
        set(c, "access_control", acl.to_string())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexjoint_common::config::InstanceName;

    #[test]
    fn zenoh_accepts_the_bridges_access_control_and_tuners_only_with_remote_tuning() {
        let keys = Keys::of(&InstanceName::new("bench-1").unwrap());
        for (tuning, users) in [(false, vec![]), (true, vec!["alice".to_owned()])] {
            let acl = bridge_access_control(&keys, &users, tuning);
            let mut c = zenoh::Config::default();
            c.insert_json5("access_control", &acl.to_string()).unwrap();
            assert_eq!(c.get_json("access_control/default_permission").unwrap(), "\"deny\"");
            assert_eq!(acl["policies"].as_array().unwrap().len(), if tuning { 2 } else { 1 });
        }
        // Asked for tuning with no tuning users: nobody may tune.
        let acl = bridge_access_control(&keys, &[], true);
        assert!(!acl.to_string().contains("tuners"));
    }
}
