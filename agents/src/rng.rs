//! Seeded random streams: one independent stream per (run seed, vehicle, stream name).
//!
//! Every noise source in the simulator draws from its own stream so that adding a sensor
//! or changing one sensor's rate does not change any other sensor's samples, and the same
//! seed always gives the same bytes. ChaCha8 is value-stable across `rand_chacha` releases.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The random number generator used everywhere in the simulator.
pub type SimRng = ChaCha8Rng;

/// FNV-1a over the stream name ([`shoal_protocol::fnv1a`], which never changes between
/// releases), then SplitMix64 mixing with the seed and vehicle index.
pub fn stream_rng(seed: u64, vehicle_index: u32, stream: &str) -> SimRng {
    let h = shoal_protocol::fnv1a(stream.bytes());
    let mut state = seed ^ h.rotate_left(17) ^ (u64::from(vehicle_index) << 32 | 0x5eed);
    let mut key = [0u8; 32];
    for chunk in key.chunks_mut(8) {
        chunk.copy_from_slice(&splitmix64(&mut state).to_le_bytes());
    }
    SimRng::from_seed(key)
}

fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn same_inputs_same_stream_and_different_inputs_differ() {
        let a: Vec<u64> = stream_rng(7, 0, "imu").random_iter().take(4).collect();
        let b: Vec<u64> = stream_rng(7, 0, "imu").random_iter().take(4).collect();
        let c: Vec<u64> = stream_rng(7, 1, "imu").random_iter().take(4).collect();
        let d: Vec<u64> = stream_rng(7, 0, "dvl").random_iter().take(4).collect();
        let e: Vec<u64> = stream_rng(8, 0, "imu").random_iter().take(4).collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(a, d);
        assert_ne!(a, e);
    }
}
