//! `--live [ADDR:PORT]` of `launch` and `logger`: where the live view (Foxglove WebSocket
//! protocol) listens. One parser for both, so they accept the same addresses.

use std::net::{SocketAddr, ToSocketAddrs};

/// Where `--live` without a value listens: the Foxglove app's default connection address.
pub const DEFAULT_LIVE_ADDR: &str = "127.0.0.1:8765";

/// The one-line help of `--live` (`-h`), shared by `launch` and `logger`.
pub const LIVE_SHORT_HELP: &str =
    "Serve a live view and live tuning for Foxglove (WebSocket) on ADDR:PORT [default: 127.0.0.1:8765]";

/// The help text of `--live` (`--help`), shared by `launch` and `logger`.
pub const LIVE_HELP: &str = "Serve a live view for Foxglove on ADDR:PORT [default without a value: 127.0.0.1:8765]: the \
    Foxglove WebSocket protocol, from the logger process. In Foxglove: Open connection -> Foxglove WebSocket -> \
    ws://ADDR:PORT. Every recorded topic, with the file's schemas and bytes, and the tunable parameters (a \
    Parameters panel; changes are checked and applied as with `flexjoint param set`). A slow client never slows \
    the recording (its messages are dropped, counted in the logger's report). Port 0 picks a free port (see \
    logger.log). Other machines can connect if ADDR is not a loopback address: the protocol has no \
    authentication.";

/// Parse `ADDR:PORT` (an IP address or a host name that resolves, e.g. `localhost:8765`).
pub fn parse_live_addr(s: &str) -> Result<SocketAddr, String> {
    if let Ok(a) = s.parse::<SocketAddr>() {
        return Ok(a);
    }
    let Some((host, port)) = s.rsplit_once(':') else {
        return Err(format!("expected ADDR:PORT (e.g. {DEFAULT_LIVE_ADDR}), not {s:?}"));
    };
    let port: u16 = port.parse().map_err(|_| format!("{port:?} is not a port number (0-65535)"))?;
    (host, port)
        .to_socket_addrs()
        .map_err(|e| format!("cannot resolve {host:?}: {e}"))?
        .next()
        .ok_or_else(|| format!("{host:?} resolves to no address"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_parse_and_bad_ones_are_refused() {
        assert_eq!(parse_live_addr(DEFAULT_LIVE_ADDR).unwrap().port(), 8765);
        assert_eq!(parse_live_addr("[::1]:9000").unwrap().port(), 9000);
        assert!(parse_live_addr("localhost:0").unwrap().ip().is_loopback());
        for bad in ["8765", "127.0.0.1:99999", "127.0.0.1:port", ""] {
            assert!(parse_live_addr(bad).is_err(), "{bad}");
        }
    }
}
