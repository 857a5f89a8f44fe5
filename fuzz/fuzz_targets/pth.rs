//! A `.pth` checkpoint as it arrives from a stranger: any bytes, read as the
//! zip + pickle format by `read_state_dict`.
#![no_main]

use mcstereo::candle::Device;
use libfuzzer_sys::fuzz_target;
use mcstereo::checkpoint::weights::read_state_dict;
use mcstereo_fuzz::{assert_names, write_input};

fuzz_target!(|data: &[u8]| {
    let path = write_input("checkpoint.pth", data);
    if let Err(e) = read_state_dict(&path, &Device::Cpu) {
        assert_names(&e, &path);
    }
});
