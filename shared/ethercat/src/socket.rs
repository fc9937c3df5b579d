//! An AF_PACKET raw socket for EtherCAT frames on one interface (Linux).
//!
//! Bound to EtherType 0x88A4 as both MainDevices bind theirs: such a socket does not receive
//! its own transmissions (they go only to ETH_P_ALL taps), so the simulator never answers its
//! own replies. `PACKET_IGNORE_OUTGOING` is set as well where the kernel has it.

use crate::segment::ETHERTYPE;
use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::time::Duration;

/// Why the socket could not be opened or used.
#[derive(Debug, thiserror::Error)]
pub enum SocketError {
    /// The interface does not exist.
    #[error("network interface {0:?} not found")]
    NoInterface(String),
    /// The interface name cannot be one (empty, too long, or with a NUL byte).
    #[error("{0:?} is not a valid network interface name")]
    BadName(String),
    /// Raw sockets need a capability the process lacks.
    #[error("opening a raw socket on {iface:?} was refused: it needs CAP_NET_RAW (run as root or grant the capability)")]
    Permission {
        /// The interface.
        iface: String,
        /// What the OS said.
        #[source]
        source: io::Error,
    },
    /// Anything else the OS refused.
    #[error("{what} on {iface:?}")]
    Os {
        /// The operation.
        what: &'static str,
        /// The interface.
        iface: String,
        /// What the OS said.
        #[source]
        source: io::Error,
    },
}

/// A raw socket bound to EtherCAT frames of one interface.
#[derive(Debug)]
pub struct RawSocket {
    fd: OwnedFd,
    ifindex: i32,
    iface: String,
}

const PACKET_IGNORE_OUTGOING: libc::c_int = 23;

impl RawSocket {
    /// Opens and binds the socket on `iface`; receives time out after `timeout` (a zero
    /// timeout would block forever, so it is raised to 1 µs).
    pub fn open(iface: &str, timeout: Duration) -> Result<Self, SocketError> {
        if iface.is_empty() || iface.len() >= libc::IFNAMSIZ || iface.contains('\0') {
            return Err(SocketError::BadName(iface.to_string()));
        }
        let name = std::ffi::CString::new(iface).map_err(|_| SocketError::BadName(iface.into()))?;
        // SAFETY: a NUL-terminated string that outlives the call.
        let ifindex = unsafe { libc::if_nametoindex(name.as_ptr()) };
        if ifindex == 0 {
            return Err(SocketError::NoInterface(iface.to_string()));
        }
        let proto = (ETHERTYPE).to_be() as libc::c_int;
        // SAFETY: plain socket(2); the result is checked.
        let fd =
            unsafe { libc::socket(libc::AF_PACKET, libc::SOCK_RAW | libc::SOCK_CLOEXEC, proto) };
        if fd < 0 {
            let e = io::Error::last_os_error();
            return Err(match e.raw_os_error() {
                Some(libc::EPERM) | Some(libc::EACCES) => SocketError::Permission {
                    iface: iface.to_string(),
                    source: e,
                },
                _ => SocketError::Os {
                    what: "socket(AF_PACKET, SOCK_RAW)",
                    iface: iface.to_string(),
                    source: e,
                },
            });
        }
        // SAFETY: fd is a fresh descriptor we own.
        let fd = unsafe { OwnedFd::from_raw_fd(fd) };
        let os = |what: &'static str| SocketError::Os {
            what,
            iface: iface.to_string(),
            source: io::Error::last_os_error(),
        };
        // SAFETY: sockaddr_ll is plain data; zeroed is a valid value.
        let mut addr: libc::sockaddr_ll = unsafe { std::mem::zeroed() };
        addr.sll_family = libc::AF_PACKET as u16;
        addr.sll_protocol = ETHERTYPE.to_be();
        addr.sll_ifindex = ifindex as i32;
        // SAFETY: addr is a valid sockaddr_ll of the given size.
        let rc = unsafe {
            libc::bind(
                fd.as_raw_fd(),
                &addr as *const libc::sockaddr_ll as *const libc::sockaddr,
                std::mem::size_of::<libc::sockaddr_ll>() as u32,
            )
        };
        if rc != 0 {
            return Err(os("bind"));
        }
        let one: libc::c_int = 1;
        // Older kernels lack the option; the protocol binding alone keeps our own frames out.
        // SAFETY: an int option of the right size.
        let _ = unsafe {
            libc::setsockopt(
                fd.as_raw_fd(),
                libc::SOL_PACKET,
                PACKET_IGNORE_OUTGOING,
                &one as *const libc::c_int as *const libc::c_void,
                std::mem::size_of::<libc::c_int>() as u32,
            )
        };
        let t = timeout.max(Duration::from_micros(1));
        let tv = libc::timeval {
            tv_sec: t.as_secs() as libc::time_t,
            tv_usec: t.subsec_micros() as libc::suseconds_t,
        };
        // SAFETY: a timeval option of the right size.
        let rc = unsafe {
            libc::setsockopt(
                fd.as_raw_fd(),
                libc::SOL_SOCKET,
                libc::SO_RCVTIMEO,
                &tv as *const libc::timeval as *const libc::c_void,
                std::mem::size_of::<libc::timeval>() as u32,
            )
        };
        if rc != 0 {
            return Err(os("setsockopt(SO_RCVTIMEO)"));
        }
        Ok(RawSocket {
            fd,
            ifindex: ifindex as i32,
            iface: iface.to_string(),
        })
    }

    /// The interface's name.
    pub fn interface(&self) -> &str {
        &self.iface
    }

    /// Receives one frame into `buf`: Some(length), or None when the timeout passed (or a
    /// signal interrupted the wait). A frame longer than `buf` is truncated to it.
    pub fn recv(&self, buf: &mut [u8]) -> Result<Option<usize>, SocketError> {
        // SAFETY: buf is valid for writes of its length.
        let n = unsafe {
            libc::recv(
                self.fd.as_raw_fd(),
                buf.as_mut_ptr() as *mut libc::c_void,
                buf.len(),
                0,
            )
        };
        if n >= 0 {
            return Ok(Some(n as usize));
        }
        let e = io::Error::last_os_error();
        match e.raw_os_error() {
            Some(libc::EAGAIN) | Some(libc::EINTR) => Ok(None),
            _ => Err(SocketError::Os {
                what: "recv",
                iface: self.iface.clone(),
                source: e,
            }),
        }
    }

    /// Sends one frame as it is (Ethernet header included).
    pub fn send(&self, frame: &[u8]) -> Result<(), SocketError> {
        // SAFETY: sockaddr_ll is plain data; zeroed is a valid value.
        let mut addr: libc::sockaddr_ll = unsafe { std::mem::zeroed() };
        addr.sll_family = libc::AF_PACKET as u16;
        addr.sll_protocol = ETHERTYPE.to_be();
        addr.sll_ifindex = self.ifindex;
        addr.sll_halen = 6;
        let dest = frame.get(..6).unwrap_or(&[0xFF; 6]);
        addr.sll_addr[..6].copy_from_slice(dest);
        // SAFETY: frame is valid for reads of its length; addr is a valid sockaddr_ll.
        let n = unsafe {
            libc::sendto(
                self.fd.as_raw_fd(),
                frame.as_ptr() as *const libc::c_void,
                frame.len(),
                0,
                &addr as *const libc::sockaddr_ll as *const libc::sockaddr,
                std::mem::size_of::<libc::sockaddr_ll>() as u32,
            )
        };
        if n < 0 {
            return Err(SocketError::Os {
                what: "send",
                iface: self.iface.clone(),
                source: io::Error::last_os_error(),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_interface_is_named() {
        let e = RawSocket::open("nosuchif0", Duration::from_millis(1)).unwrap_err();
        assert!(
            matches!(e, SocketError::NoInterface(ref n) if n == "nosuchif0"),
            "{e}"
        );
        assert!(e.to_string().contains("nosuchif0"));
        let e = RawSocket::open("", Duration::from_millis(1)).unwrap_err();
        assert!(matches!(e, SocketError::BadName(_)), "{e}");
    }
}
