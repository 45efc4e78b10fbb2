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
//!
//! The live view's connections are bounded from this process's own descriptors instead
//! ([`shut_down_beyond`]): the SDK accepts every one and offers no way to refuse one.

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};

/// The kernel's socket state "established", as `/proc/net/tcp` prints it and as `TCP_INFO` gives it.
const ESTABLISHED: &str = "01";
const TCP_ESTABLISHED: u8 = 1;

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

/// Whether the address `a` of a socket table is the server's (an IPv4-mapped IPv6 address as
/// its IPv4 one; a server on 0.0.0.0 or :: serves every address of its port).
fn is_served_by(a: SocketAddr, server: SocketAddr) -> bool {
    let ip = |ip: IpAddr| match ip {
        IpAddr::V6(v6) => v6.to_ipv4_mapped().map_or(IpAddr::V6(v6), IpAddr::V4),
        v4 => v4,
    };
    a.port() == server.port() && (ip(a.ip()) == ip(server.ip()) || server.ip().is_unspecified())
}

/// One established socket of a socket table: its remote address and owner.
struct Established {
    remote: SocketAddr,
    uid: u32,
}

/// The established sockets of `table` (the text of `/proc/net/tcp` or `tcp6`).
fn established(table: &str) -> impl Iterator<Item = Established> + '_ {
    table.lines().skip(1).filter_map(|line| {
        let f: Vec<&str> = line.split_whitespace().collect();
        // sl local_address rem_address st tx:rx tr:when retrnsmt uid timeout inode ...
        if *f.get(3)? != ESTABLISHED {
            return None;
        }
        Some(Established { remote: parse_addr(f.get(2)?)?, uid: f.get(7)?.parse().ok()? })
    })
}

/// The owners (uids) of the established sockets of `table` whose remote end is `server`: the
/// local clients of a server listening there.
pub fn client_uids(table: &str, server: SocketAddr) -> Vec<u32> {
    established(table).filter(|s| is_served_by(s.remote, server)).map(|s| s.uid).collect()
}

/// A socket address from the kernel (`getsockname`, `getpeername`): IPv4 or IPv6, else none.
fn socket_addr(ss: &libc::sockaddr_storage) -> Option<SocketAddr> {
    match libc::c_int::from(ss.ss_family) {
        libc::AF_INET => {
            // SAFETY: the family says the storage holds a sockaddr_in, which it is large enough for.
            let a = unsafe { &*(ss as *const libc::sockaddr_storage).cast::<libc::sockaddr_in>() };
            Some(SocketAddr::new(IpAddr::V4(Ipv4Addr::from(a.sin_addr.s_addr.to_ne_bytes())), u16::from_be(a.sin_port)))
        }
        libc::AF_INET6 => {
            // SAFETY: as above, for sockaddr_in6.
            let a = unsafe { &*(ss as *const libc::sockaddr_storage).cast::<libc::sockaddr_in6>() };
            Some(SocketAddr::new(IpAddr::V6(Ipv6Addr::from(a.sin6_addr.s6_addr)), u16::from_be(a.sin6_port)))
        }
        _ => None,
    }
}

/// The local address of descriptor `fd` if it is an established TCP socket (not a listening
/// one, not one already shut down and ending).
fn established_local_addr(fd: i32) -> Option<SocketAddr> {
    // SAFETY: getsockopt/getsockname write at most `len` bytes into the zeroed structures; on a
    // descriptor that is not a TCP socket (or was closed meanwhile) they fail and nothing is read.
    unsafe {
        let mut info: libc::tcp_info = std::mem::zeroed();
        let mut len = std::mem::size_of::<libc::tcp_info>() as libc::socklen_t;
        let info_ptr = (&mut info as *mut libc::tcp_info).cast();
        if libc::getsockopt(fd, libc::IPPROTO_TCP, libc::TCP_INFO, info_ptr, &mut len) != 0
            || info.tcpi_state != TCP_ESTABLISHED
        {
            return None;
        }
        let mut ss: libc::sockaddr_storage = std::mem::zeroed();
        let mut len = std::mem::size_of::<libc::sockaddr_storage>() as libc::socklen_t;
        if libc::getsockname(fd, (&mut ss as *mut libc::sockaddr_storage).cast(), &mut len) != 0 {
            return None;
        }
        socket_addr(&ss)
    }
}

/// The connections this process accepted as the server at `server`: (socket inode, descriptor),
/// oldest first (socket inodes are numbered as sockets are made).
///
/// From this process's own descriptors (`/proc/self/fd`, `fstat`, `TCP_INFO`, `getsockname`),
/// not the kernel's socket table: reading `/proc/net/tcp` walks every TCP socket of the host, a
/// cost that grows with the flood the gate must keep up with (with it the flood test's logger grew
/// +150 MB at the flood's height, without it +4 MB: `cargo test --test live a_thousand`).
fn accepted_connections(server: SocketAddr) -> Vec<(u64, i32)> {
    let Ok(fds) = std::fs::read_dir("/proc/self/fd") else { return Vec::new() };
    let mut found: Vec<(u64, i32)> = fds
        .filter_map(|e| {
            let fd: i32 = e.ok()?.file_name().to_str()?.parse().ok()?;
            // SAFETY: fstat on a descriptor number of this process: at worst EBADF.
            let inode = unsafe {
                let mut st: libc::stat = std::mem::zeroed();
                (libc::fstat(fd, &mut st) == 0 && st.st_mode & libc::S_IFMT == libc::S_IFSOCK).then_some(st.st_ino)?
            };
            is_served_by(established_local_addr(fd)?, server).then_some((inode, fd))
        })
        .collect();
    found.sort_unstable();
    found
}

/// Shut down this process's accepted connections of `server` beyond the oldest `max`; how many.
///
/// Why: the SDK accepts every connection and gives no way to refuse or close one, and each costs
/// it about 150 KB while it lasts (issue #25 item 10). The descriptors are the SDK's:
/// each is checked to still be that socket (`fstat`'s inode) just before, and only shut down,
/// never closed — the SDK then sees its connection end and drops the client itself.
pub fn shut_down_beyond(server: SocketAddr, max: usize) -> usize {
    let mut n = 0;
    for (inode, fd) in accepted_connections(server).into_iter().skip(max) {
        // SAFETY: fstat and shutdown on a descriptor number of this process: at worst EBADF or
        // ENOTSOCK if it was closed meanwhile; a reused number is caught by the inode check.
        unsafe {
            let mut st: libc::stat = std::mem::zeroed();
            if libc::fstat(fd, &mut st) == 0
                && st.st_mode & libc::S_IFMT == libc::S_IFSOCK
                && st.st_ino == inode
                && libc::shutdown(fd, libc::SHUT_RDWR) == 0
            {
                n += 1;
            }
        }
    }
    n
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
    fn connections_beyond_the_limit_are_shut_down_newest_first_and_the_rest_kept() {
        use std::io::{Read, Write};
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let server = listener.local_addr().unwrap();
        let mut clients = Vec::new();
        let mut accepted = Vec::new();
        for _ in 0..5 {
            clients.push(std::net::TcpStream::connect(server).unwrap());
            accepted.push(listener.accept().unwrap().0);
        }
        assert_eq!(accepted_connections(server).len(), 5);
        assert_eq!(shut_down_beyond(server, 2), 3);
        for (i, c) in clients.iter_mut().enumerate() {
            c.set_read_timeout(Some(std::time::Duration::from_millis(200))).unwrap();
            let mut b = [0u8; 1];
            let ended = matches!(c.read(&mut b), Ok(0));
            assert_eq!(ended, i >= 2, "client {i}: the oldest two stay, the newest three end");
        }
        // The two kept still carry data.
        accepted[0].write_all(b"x").unwrap();
        let mut b = [0u8; 1];
        clients[0].read_exact(&mut b).unwrap();
        assert_eq!(shut_down_beyond(server, 2), 0, "nothing more to do");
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
