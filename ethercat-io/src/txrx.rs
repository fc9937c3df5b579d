//! The NIC: one raw `AF_PACKET` socket bound to the EtherCAT ethertype on one interface, and
//! the thread that moves ethercrab's frames through it.
//!
//! ethercrab's own `std::tx_rx_task` ends on the first frame it cannot match (a reply that
//! came after its frame timed out, say) and on the first failed send (the link went down);
//! its `PduTx`/`PduRx` halves are gone with it, and with a static `PduStorage` that can only
//! be split once, so is the bus. This loop counts such frames instead and goes on, so the
//! bridge can recover from lost frames and link loss without exiting. It also allocates
//! nothing per frame (one receive buffer for the thread's life).

use ethercrab::{PduRx, PduTx};
use std::os::fd::RawFd;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::task::{Wake, Waker};
use thiserror::Error;

/// The EtherCAT ethertype.
const ETHERCAT_ETHERTYPE: u16 = 0x88A4;

/// Why the interface could not be opened.
#[derive(Debug, Error)]
pub enum OpenError {
    /// The process may not open a raw socket (it needs CAP_NET_RAW).
    #[error(
        "no permission for a raw socket on {iface}: ethercat-io needs CAP_NET_RAW (run it as \
         root, or `setcap cap_net_raw+ep` its binary) ({cause})"
    )]
    NoPermission {
        /// The network interface.
        iface: String,
        /// The operating system's error.
        cause: std::io::Error,
    },
    /// No such network interface.
    #[error("network interface {iface:?} does not exist ({cause})")]
    NoInterface {
        /// The interface's name as given.
        iface: String,
        /// The operating system's error.
        cause: std::io::Error,
    },
    /// A socket call failed.
    #[error("network interface {iface:?}: {what}: {cause}")]
    Socket {
        /// The network interface.
        iface: String,
        /// The call that failed ("socket(AF_PACKET)", "bind", "eventfd", …).
        what: &'static str,
        /// The operating system's error.
        cause: std::io::Error,
    },
}

/// What the TX/RX thread saw, for the bus status (read outside the cycle).
#[derive(Debug, Default)]
pub struct TxRxCounters {
    /// Frames sent.
    pub sent: AtomicU64,
    /// Frames received and handed to ethercrab.
    pub received: AtomicU64,
    /// Sends that failed (the link is down, the interface went away).
    pub send_errors: AtomicU64,
    /// Received EtherCAT frames that matched no frame in flight (late or foreign replies).
    pub unmatched: AtomicU64,
}

/// The raw socket, opened and bound.
struct RawSocket {
    fd: RawFd,
}

impl Drop for RawSocket {
    fn drop(&mut self) {
        // SAFETY: our own descriptor, closed once.
        unsafe {
            libc::close(self.fd);
        }
    }
}

fn ifindex(fd: RawFd, iface: &str) -> std::io::Result<libc::c_int> {
    #[repr(C)]
    struct IfReq {
        name: [libc::c_char; libc::IF_NAMESIZE],
        index: libc::c_int,
        _pad: [u8; 20],
    }
    let mut req = IfReq {
        name: [0; libc::IF_NAMESIZE],
        index: 0,
        _pad: [0; 20],
    };
    if iface.len() >= libc::IF_NAMESIZE || iface.as_bytes().contains(&0) {
        return Err(std::io::Error::from_raw_os_error(libc::ENODEV));
    }
    for (d, s) in req.name.iter_mut().zip(iface.as_bytes()) {
        *d = *s as libc::c_char;
    }
    // SAFETY: SIOCGIFINDEX reads the name and writes the index of a struct ifreq, which
    // `IfReq` lays out (name, then the union, padded to its size).
    let r = unsafe { libc::ioctl(fd, libc::SIOCGIFINDEX, &mut req as *mut IfReq) };
    if r < 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(req.index)
}

impl RawSocket {
    fn open(iface: &str) -> Result<Self, OpenError> {
        let proto = (ETHERCAT_ETHERTYPE.to_be()) as libc::c_int;
        // SAFETY: plain socket(2).
        let fd =
            unsafe { libc::socket(libc::AF_PACKET, libc::SOCK_RAW | libc::SOCK_CLOEXEC, proto) };
        if fd < 0 {
            let cause = std::io::Error::last_os_error();
            return Err(match cause.raw_os_error() {
                Some(libc::EPERM) | Some(libc::EACCES) => OpenError::NoPermission {
                    iface: iface.into(),
                    cause,
                },
                _ => OpenError::Socket {
                    iface: iface.into(),
                    what: "socket(AF_PACKET)",
                    cause,
                },
            });
        }
        let sock = RawSocket { fd };
        let index = ifindex(fd, iface).map_err(|cause| match cause.raw_os_error() {
            Some(libc::ENODEV) | Some(libc::ENXIO) => OpenError::NoInterface {
                iface: iface.into(),
                cause,
            },
            _ => OpenError::Socket {
                iface: iface.into(),
                what: "SIOCGIFINDEX",
                cause,
            },
        })?;
        // SAFETY: a zeroed sockaddr_ll is valid; the fields set are those bind(2) reads.
        let mut addr: libc::sockaddr_ll = unsafe { std::mem::zeroed() };
        addr.sll_family = libc::AF_PACKET as u16;
        addr.sll_protocol = ETHERCAT_ETHERTYPE.to_be();
        addr.sll_ifindex = index;
        // SAFETY: bind(2) with a sockaddr_ll of its size.
        let r = unsafe {
            libc::bind(
                fd,
                &addr as *const libc::sockaddr_ll as *const libc::sockaddr,
                std::mem::size_of::<libc::sockaddr_ll>() as libc::socklen_t,
            )
        };
        if r < 0 {
            return Err(OpenError::Socket {
                iface: iface.into(),
                what: "bind",
                cause: std::io::Error::last_os_error(),
            });
        }
        Ok(sock)
    }
}

/// An eventfd the frames' producers wake the thread through.
struct EventFd(RawFd);

impl Wake for EventFd {
    fn wake(self: Arc<Self>) {
        self.wake_by_ref();
    }
    fn wake_by_ref(self: &Arc<Self>) {
        let one: u64 = 1;
        // SAFETY: an 8-byte write to our eventfd.
        unsafe {
            libc::write(self.0, &one as *const u64 as *const libc::c_void, 8);
        }
    }
}

/// The running TX/RX thread; stops it when dropped.
pub struct TxRx {
    stop: Arc<AtomicBool>,
    wake: Waker,
    thread: Option<std::thread::JoinHandle<()>>,
    /// Its frame counters, shared with the TX/RX thread.
    pub counters: Arc<TxRxCounters>,
}

impl Drop for TxRx {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        self.wake.wake_by_ref();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl TxRx {
    /// Opens `iface` (errors: no such interface, no CAP_NET_RAW) and starts the thread that
    /// sends what ethercrab queues and hands it what comes back. Not real-time.
    pub fn start(iface: &str, tx: PduTx<'static>, rx: PduRx<'static>) -> Result<TxRx, OpenError> {
        let sock = RawSocket::open(iface)?;
        // SAFETY: plain eventfd(2).
        let efd = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
        if efd < 0 {
            return Err(OpenError::Socket {
                iface: iface.into(),
                what: "eventfd",
                cause: std::io::Error::last_os_error(),
            });
        }
        let wake = Waker::from(Arc::new(EventFd(efd)));
        let stop = Arc::new(AtomicBool::new(false));
        let counters = Arc::new(TxRxCounters::default());
        let thread = {
            let (stop, wake, counters) = (stop.clone(), wake.clone(), counters.clone());
            std::thread::Builder::new()
                .name("ethercat-txrx".into())
                .spawn(move || run(sock, efd, tx, rx, wake, &stop, &counters))
                .map_err(|cause| OpenError::Socket {
                    iface: iface.into(),
                    what: "spawning the TX/RX thread",
                    cause,
                })?
        };
        Ok(TxRx {
            stop,
            wake,
            thread: Some(thread),
            counters,
        })
    }
}

/// The thread: send every sendable frame, then wait (poll(2)) for a reply or for a new frame
/// to send. A failed send leaves the frame to time out in ethercrab (so the exchange is
/// reported lost) and backs off 1 ms, so a link that is down is not spun on.
fn run(
    sock: RawSocket,
    efd: RawFd,
    mut tx: PduTx<'static>,
    mut rx: PduRx<'static>,
    wake: Waker,
    stop: &AtomicBool,
    counters: &TxRxCounters,
) {
    let mut buf = [0u8; 2048];
    while !stop.load(Ordering::Relaxed) {
        tx.replace_waker(&wake);
        let mut backoff = false;
        while let Some(frame) = tx.next_sendable_frame() {
            let r = frame.send_blocking(|data| {
                // SAFETY: send(2) of a slice we hold.
                let n = unsafe {
                    libc::send(sock.fd, data.as_ptr() as *const libc::c_void, data.len(), 0)
                };
                if n < 0 {
                    Err(ethercrab::error::Error::SendFrame)
                } else {
                    Ok(n as usize)
                }
            });
            match r {
                Ok(_) => {
                    counters.sent.fetch_add(1, Ordering::Relaxed);
                }
                Err(_) => {
                    counters.send_errors.fetch_add(1, Ordering::Relaxed);
                    backoff = true;
                    break;
                }
            }
        }
        let mut fds = [
            libc::pollfd {
                fd: sock.fd,
                events: libc::POLLIN,
                revents: 0,
            },
            libc::pollfd {
                fd: efd,
                events: libc::POLLIN,
                revents: 0,
            },
        ];
        // A failed send is retried after 1 ms (the frame is still sendable, and nothing would
        // wake this thread for it); otherwise wait for a reply or a frame to send.
        let timeout_ms = if backoff { 1 } else { 100 };
        // SAFETY: poll(2) on two pollfds we own.
        let n = unsafe { libc::poll(fds.as_mut_ptr(), 2, timeout_ms) };
        if n <= 0 {
            continue;
        }
        if fds[1].revents & libc::POLLIN != 0 {
            let mut v: u64 = 0;
            // SAFETY: an 8-byte read from our eventfd.
            unsafe {
                libc::read(efd, &mut v as *mut u64 as *mut libc::c_void, 8);
            }
        }
        if fds[0].revents & libc::POLLIN != 0 {
            loop {
                // SAFETY: recv(2) into our buffer, without blocking.
                let n = unsafe {
                    libc::recv(
                        sock.fd,
                        buf.as_mut_ptr() as *mut libc::c_void,
                        buf.len(),
                        libc::MSG_DONTWAIT,
                    )
                };
                if n <= 0 {
                    break;
                }
                match rx.receive_frame(&buf[..n as usize]) {
                    Ok(ethercrab::ReceiveAction::Processed) => {
                        counters.received.fetch_add(1, Ordering::Relaxed);
                    }
                    Ok(ethercrab::ReceiveAction::Ignored) => {}
                    Err(_) => {
                        counters.unmatched.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        } else if fds[0].revents & (libc::POLLERR | libc::POLLHUP | libc::POLLNVAL) != 0 {
            // The interface went away or reports an error: do not spin on it.
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }
    // SAFETY: our eventfd, closed once, after the last wake could use it... the waker may
    // outlive the thread (held by ethercrab's storage), so the descriptor is left open: one
    // per process, closed at exit.
    let _ = efd;
}
