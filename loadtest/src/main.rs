//! The load generator for posebridge lands here (issue 3).

fn main() {
    eprintln!("posebridge-loadtest: not built yet (issue 3)");
    std::process::exit(2);
}
