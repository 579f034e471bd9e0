//! Free TCP ports for the processes' metrics servers.
//!
//! The launcher picks every port before it starts anything, so it can write the Prometheus
//! scrape config up front and print where each process serves. A port is found by binding port
//! 0 and releasing it; the short window before the child binds it is acceptable on one machine.

use std::net::TcpListener;

/// Returns `n` distinct free ports on `host`.
pub fn free_ports(host: &str, n: usize) -> std::io::Result<Vec<u16>> {
    // Hold every listener until all are chosen so the same port is not handed out twice.
    let listeners: Vec<TcpListener> = (0..n)
        .map(|_| TcpListener::bind((host, 0)))
        .collect::<Result<_, _>>()?;
    listeners
        .iter()
        .map(|l| l.local_addr().map(|a| a.port()))
        .collect()
}
