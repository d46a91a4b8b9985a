fn main() {
    println!("gonio-sim {}", env!("CARGO_PKG_VERSION"));
}
