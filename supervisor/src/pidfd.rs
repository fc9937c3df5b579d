//! Processes the supervisor did not start, by pidfd (pidfd_open(2)): a predecessor's, taken
//! over, or an orphaned deployment's, stopped. A pidfd names one process for good, so a
//! signal can never reach another that reused its pid.

use std::os::fd::OwnedFd;

/// A pidfd for `pid`, None if there is no such process.
pub fn open(pid: rustix::process::Pid) -> Option<OwnedFd> {
    rustix::process::pidfd_open(pid, rustix::process::PidfdFlags::empty()).ok()
}

/// Whether the process behind a pidfd has exited, waiting up to `timeout_ms`.
pub fn pidfd_exited(fd: &OwnedFd, timeout_ms: i32) -> bool {
    use std::os::fd::AsRawFd;
    let mut p = libc::pollfd {
        fd: fd.as_raw_fd(),
        events: libc::POLLIN,
        revents: 0,
    };
    // SAFETY: poll(2) on one valid pollfd that lives for the call.
    let n = unsafe { libc::poll(&mut p, 1, timeout_ms) };
    n > 0 && p.revents & (libc::POLLIN | libc::POLLHUP | libc::POLLERR) != 0
}

/// Sends `sig` through a pidfd (never to a process that reused the pid).
pub fn pidfd_signal(fd: &OwnedFd, sig: libc::c_int) -> std::io::Result<()> {
    use std::os::fd::AsRawFd;
    // SAFETY: pidfd_send_signal(2) with a valid pidfd, no siginfo, no flags.
    let rc = unsafe {
        libc::syscall(
            libc::SYS_pidfd_send_signal,
            fd.as_raw_fd(),
            sig,
            std::ptr::null::<libc::siginfo_t>(),
            0,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// SIGTERM through the pidfd, SIGKILL if it has not exited within `grace_ms`.
pub fn pidfd_terminate(fd: &OwnedFd, grace_ms: u64) {
    if pidfd_signal(fd, libc::SIGTERM).is_err() || pidfd_exited(fd, grace_ms as i32) {
        return;
    }
    let _ = pidfd_signal(fd, libc::SIGKILL);
    let _ = pidfd_exited(fd, 1000);
}
