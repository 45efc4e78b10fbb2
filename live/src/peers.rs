//! Who is connected to the live view: the local users behind its TCP clients, from the kernel's
//! socket tables (`/proc/net/tcp`, `/proc/net/tcp6`).
//!
//! Why: the Foxglove WebSocket protocol carries no identity, and the SDK does not give a
//! parameter request's peer address, so a request cannot be traced to the user who sent it. What
//! the kernel does say is which user owns each socket connected to the live view's port (for a
//! client on this host; a client on another host shows no local socket). With tuning on, a change
//! is therefore taken only while every local client connected to the live view belongs to the
//! stack's own user — the rule `flexjoint param` follows through iceoryx2's owner-only files — and
//! refused, naming the other user, while any other user's client is connected
//! (`params::Handler`). Clients from other hosts cannot be told apart here: the live view listens
//! on 127.0.0.1 unless told otherwise (docs/LOGGING.md).

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};

/// The kernel's socket state "established".
const ESTABLISHED: &str = "01";

/// An address of `/proc/net/tcp` (`0100007F:1F90`: the IPv4 address as a native-endian u32 in
/// hex, the port in hex) or `/proc/net/tcp6` (four native-endian u32 words).
fn parse_addr(text: &str) -> Option<SocketAddr> {
    let (ip, port) = text.split_once(':')?;
    let port = u16::from_str_radix(port, 16).ok()?;
    let ip = match ip.len() {
        8 => IpAddr::V4(Ipv4Addr::from(u32::from_str_radix(ip, 16).ok()?.to_ne_bytes())),
        32 => {
            let mut bytes = [0u8; 16];
            for (i, chunk) in bytes.chunks_mut(4).enumerate() {
                let word = u32::from_str_radix(ip.get(i * 8..i * 8 + 8)?, 16).ok()?;
                chunk.copy_from_slice(&word.to_ne_bytes());
            }
            IpAddr::V6(Ipv6Addr::from(bytes))
        }
        _ => return None,
    };
    Some(SocketAddr::new(ip, port))
}

/// The owners (uids) of the established sockets of `table` (the text of `/proc/net/tcp` or
/// `tcp6`) whose remote end is `server`: the local clients of a server listening there.
pub fn client_uids(table: &str, server: SocketAddr) -> Vec<u32> {
    let same = |a: SocketAddr| {
        let ip = |ip: IpAddr| match ip {
            IpAddr::V6(v6) => v6.to_ipv4_mapped().map_or(IpAddr::V6(v6), IpAddr::V4),
            v4 => v4,
        };
        a.port() == server.port() && (ip(a.ip()) == ip(server.ip()) || server.ip().is_unspecified())
    };
    table
        .lines()
        .skip(1)
        .filter_map(|line| {
            let f: Vec<&str> = line.split_whitespace().collect();
            // sl local_address rem_address st tx:rx tr:when retrnsmt uid ...
            let (remote, state, uid) = (parse_addr(f.get(2)?)?, *f.get(3)?, f.get(7)?.parse().ok()?);
            (state == ESTABLISHED && same(remote)).then_some(uid)
        })
        .collect()
}

/// The uids other than `me` that own a local client of the server at `server`, each once.
pub fn other_users_connected(server: SocketAddr, me: u32) -> Vec<u32> {
    let mut uids: Vec<u32> = ["/proc/net/tcp", "/proc/net/tcp6"]
        .iter()
        .filter_map(|p| std::fs::read_to_string(p).ok())
        .flat_map(|t| client_uids(&t, server))
        .filter(|u| *u != me)
        .collect();
    uids.sort_unstable();
    uids.dedup();
    uids
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A table as the kernel prints it: the server listening on 127.0.0.1:8765 (0x223D), its
    /// accepted socket (uid 0), a client of uid 0 and one of uid 1000, and a client of another
    /// port; one line of a closed connection (state 06, TIME_WAIT).
    const TABLE: &str = "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode
   0: 0100007F:223D 00000000:0000 0A 00000000:00000000 00:00000000 00000000     0        0 1001 1 0000000000000000 100 0 0 10 0
   1: 0100007F:223D 0100007F:9C40 01 00000000:00000000 00:00000000 00000000     0        0 1002 1 0000000000000000 20 4 30 10 -1
   2: 0100007F:9C40 0100007F:223D 01 00000000:00000000 00:00000000 00000000     0        0 1003 1 0000000000000000 20 4 30 10 -1
   3: 0100007F:9C41 0100007F:223D 01 00000000:00000000 00:00000000 00000000  1000        0 1004 1 0000000000000000 20 4 30 10 -1
   4: 0100007F:9C42 0100007F:1F90 01 00000000:00000000 00:00000000 00000000  1001        0 1005 1 0000000000000000 20 4 30 10 -1
   5: 0100007F:9C43 0100007F:223D 06 00000000:00000000 00:00000000 00000000  1002        0 0 3 0000000000000000
";

    #[test]
    fn the_local_clients_of_a_server_and_their_users_are_read_from_the_socket_table() {
        let server: SocketAddr = "127.0.0.1:8765".parse().unwrap();
        assert_eq!(parse_addr("0100007F:223D"), Some(server));
        assert_eq!(client_uids(TABLE, server), vec![0, 1000]);
        assert_eq!(client_uids(TABLE, "127.0.0.1:8080".parse().unwrap()), vec![1001]);
        assert_eq!(client_uids(TABLE, "0.0.0.0:8765".parse().unwrap()), vec![0, 1000]);
        // IPv6 (::ffff:127.0.0.1 as tcp6 prints it) matches the same server.
        let v6 = "  sl  local_address                         remote_address                        st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode
   0: 0000000000000000FFFF00000100007F:9C44 0000000000000000FFFF00000100007F:223D 01 00000000:00000000 00:00000000 00000000   1000        0 1006 1
";
        assert_eq!(client_uids(v6, server), vec![1000]);
        assert_eq!(parse_addr("garbage"), None);
    }

    #[test]
    fn this_processs_own_client_is_seen_with_its_uid() {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let server = listener.local_addr().unwrap();
        let _client = std::net::TcpStream::connect(server).unwrap();
        let _accepted = listener.accept().unwrap();
        // SAFETY: geteuid has no preconditions.
        let me = unsafe { libc::geteuid() };
        let table = std::fs::read_to_string("/proc/net/tcp").unwrap();
        assert_eq!(client_uids(&table, server), vec![me]);
        assert!(other_users_connected(server, me).is_empty());
        assert_eq!(other_users_connected(server, me + 1), vec![me]);
    }
}
