//! A converted model folder: `config.json` + `model.safetensors`, loaded by
//! `MCStereo::from_pretrained`. The input is the config, a NUL byte, then the
//! safetensors file (JSON holds no NUL; without one the weights are empty).
#![no_main]

use mcstereo::candle::Device;
use libfuzzer_sys::fuzz_target;
use mcstereo::checkpoint::pretrained::{CONFIG_FILE, WEIGHTS_FILE};
use mcstereo::MCStereo;
use mcstereo_fuzz::{assert_names, write_input};

fuzz_target!(|data: &[u8]| {
    let (config, weights) = match data.iter().position(|&b| b == 0) {
        Some(nul) => (&data[..nul], &data[nul + 1..]),
        None => (data, &[][..]),
    };
    let config_path = write_input(&format!("model/{CONFIG_FILE}"), config);
    write_input(&format!("model/{WEIGHTS_FILE}"), weights);
    let folder = config_path.parent().expect("the model folder");
    let source = folder.to_str().expect("a UTF-8 scratch path");
    if let Err(e) = MCStereo::from_pretrained(source, &Device::Cpu) {
        assert_names(&e, folder);
    }
});
