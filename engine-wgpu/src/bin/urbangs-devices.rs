//! `urbangs devices`: lists the wgpu adapters the wgpu engine can use, with
//! the index the runner's GPU slot (and `--device`) selects them by.
//! Exit code 0 even when none is found (it says what to install).

fn main() -> std::process::ExitCode {
    let json = std::env::args().skip(1).any(|a| a == "--json");
    if std::env::args().skip(1).any(|a| a == "-h" || a == "--help") {
        println!(
            "usage: urbangs devices [--json]\nLists wgpu adapters: index, name, type, backend, binding limit, float atomics."
        );
        return std::process::ExitCode::SUCCESS;
    }
    let list = urbangs_wgpu::list_adapters();
    if json {
        let rows: Vec<String> = list
            .iter()
            .map(|a| {
                format!(
                    "{{\"index\":{},\"name\":{:?},\"type\":{:?},\"backend\":{:?},\"driver\":{:?},\"gpu\":{},\"max_storage_buffer_binding_size\":{},\"max_buffer_size\":{},\"float32_atomics\":{}}}",
                    a.index, a.name, a.device_type, a.backend, a.driver, a.is_gpu,
                    a.max_storage_buffer_binding_size, a.max_buffer_size, a.float32_atomics
                )
            })
            .collect();
        println!("[{}]", rows.join(","));
        return std::process::ExitCode::SUCCESS;
    }
    if list.is_empty() {
        println!(
            "no wgpu adapter found; on a machine without a GPU install Debian's \
             mesa-vulkan-drivers (lavapipe) to run the wgpu engine in software"
        );
    }
    for a in &list {
        println!(
            "{}: {} ({}, {}, {}) binding limit {} MiB, buffer limit {} MiB, float atomics: {}",
            a.index,
            a.name,
            a.device_type,
            a.backend,
            if a.driver.is_empty() {
                "driver unknown"
            } else {
                &a.driver
            },
            a.max_storage_buffer_binding_size >> 20,
            a.max_buffer_size >> 20,
            if a.float32_atomics {
                "yes"
            } else {
                "no (compare-exchange)"
            }
        );
    }
    std::process::ExitCode::SUCCESS
}
