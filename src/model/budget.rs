//! How much memory this process may still take, from every limit Linux puts
//! on it: the memory available, the process's own cgroup (v1 or v2, with its
//! ancestors), and the address-space and data rlimits. A container, a
//! Kubernetes pod, a Slurm job and a `ulimit -v` each show only in one of
//! them, so the budget is the least.
//!
//! Every file is read under a root folder, `/` for the real process, so that
//! tests can lay out fake `/proc` and cgroup trees.

use std::fmt;
use std::path::Path;

use mcstereo_kernels::alloc::malloc_free_bytes;

/// The limit a budget comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Limit {
    /// `MemAvailable` of /proc/meminfo.
    Available,
    /// The memory limit of the process's cgroup (or an ancestor's), less its usage.
    Cgroup,
    /// `RLIMIT_AS` (`ulimit -v`) less the address space mapped now.
    AddressSpace,
    /// `RLIMIT_DATA` (`ulimit -d`) less the data mapped now.
    Data,
    /// The memory of a wasm32 module (a browser tab), which cannot grow past 4 GiB.
    Wasm32,
}

impl fmt::Display for Limit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Limit::Available => "the memory available",
            Limit::Cgroup => "the cgroup",
            Limit::AddressSpace => "the address-space limit (RLIMIT_AS, ulimit -v)",
            Limit::Data => "the data-size limit (RLIMIT_DATA, ulimit -d)",
            Limit::Wasm32 => "the memory of a WebAssembly module",
        })
    }
}

/// Bytes this process may still allocate, and the limit that binds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Budget {
    pub bytes: usize,
    pub limit: Limit,
}

/// The budget of this process now; `None` where no limit can be read (not
/// Linux, not wasm32).
pub fn budget() -> Option<Budget> {
    if cfg!(target_arch = "wasm32") {
        return Some(Budget {
            bytes: WASM32_BYTES,
            limit: Limit::Wasm32,
        });
    }
    budget_under(Path::new("/"), malloc_free_bytes())
}

/// 3 of the 4 GiB a wasm32 module can address: the rest holds the copies the
/// page keeps (the files, the outputs) and the allocator's slack. It is also
/// below the estimate of a size too large to count in a 32-bit usize, which
/// saturates at 4 GiB.
const WASM32_BYTES: usize = 3 << 30;

/// The least of the limits readable under `root` (a folder standing for `/`),
/// where `free_heap` bytes of the mapped space are malloc's free memory: a
/// run reuses them, so they do not count against the rlimits.
pub fn budget_under(root: &Path, free_heap: usize) -> Option<Budget> {
    let status = read(root, "proc/self/status");
    let limits = read(root, "proc/self/limits");
    let mapped = |field| status.as_deref().and_then(|s| field_bytes(s, field));
    let rlimit = |name| limits.as_deref().and_then(|l| soft_limit(l, name));
    let left = |limit: Option<usize>, used: Option<usize>| {
        let used = used.unwrap_or(0).saturating_sub(free_heap);
        limit.map(|l| l.saturating_sub(used))
    };
    let candidates = [
        (
            read(root, "proc/meminfo").and_then(|m| field_bytes(&m, "MemAvailable")),
            Limit::Available,
        ),
        (cgroup_room(root), Limit::Cgroup),
        (
            left(rlimit("Max address space"), mapped("VmSize")),
            Limit::AddressSpace,
        ),
        (left(rlimit("Max data size"), mapped("VmData")), Limit::Data),
    ];
    candidates
        .into_iter()
        .filter_map(|(bytes, limit)| {
            Some(Budget {
                bytes: bytes?,
                limit,
            })
        })
        .min_by_key(|b| b.bytes)
}

/// Address space in use now: mapped (`VmSize`) less malloc's free memory.
/// What it grows by over a run, once the run's temporaries are freed, is
/// what the run keeps.
pub fn address_space_in_use() -> Option<usize> {
    let status = read(Path::new("/"), "proc/self/status")?;
    Some(field_bytes(&status, "VmSize")?.saturating_sub(malloc_free_bytes()))
}

/// Hands the free memory of malloc's heap back to the system, so that the
/// limits read next count only what is in use; whether it could (glibc).
/// A run frees what it took, but where the heap is not trimmed (the CLI's
/// malloc settings) the freed memory still counts in every limit above, and
/// a second pair of the same size would be refused.
pub fn release_free_heap() -> bool {
    mcstereo_kernels::alloc::release_free_heap()
}

fn read(root: &Path, relative: &str) -> Option<String> {
    std::fs::read_to_string(root.join(relative)).ok()
}

/// A `Name:   123 kB` field of /proc/meminfo or /proc/self/status, in bytes.
fn field_bytes(text: &str, name: &str) -> Option<usize> {
    let line = text.lines().find(|l| l.split(':').next() == Some(name))?;
    let kib: usize = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

/// The soft limit of a /proc/self/limits row; `None` when unlimited.
fn soft_limit(text: &str, name: &str) -> Option<usize> {
    let rest = text.lines().find_map(|l| l.strip_prefix(name))?;
    rest.split_whitespace().next()?.parse().ok()
}

/// The least room (limit less usage) of the process's memory cgroup and its
/// ancestors: a parent's limit binds its children too.
fn cgroup_room(root: &Path) -> Option<usize> {
    let own = read(root, "proc/self/cgroup")?;
    let (mount, files, path) = own_memory_cgroup(&own)?;
    let mount = root.join(mount);
    let mut dir = path.trim_start_matches('/');
    let mut least: Option<usize> = None;
    loop {
        let room = cgroup_files_room(&mount.join(dir), files);
        least = match (least, room) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        match dir.rsplit_once('/') {
            Some((parent, _)) => dir = parent,
            None if !dir.is_empty() => dir = "",
            None => return least,
        }
    }
}

/// Where the process's memory cgroup is: the mount (relative to the root),
/// the (limit, usage) file names, and the cgroup's path under the mount.
/// A v1 memory controller wins over the v2 line where both are listed.
fn own_memory_cgroup(own: &str) -> Option<(&'static str, (&'static str, &'static str), &str)> {
    fn entry(line: &str) -> Option<(&str, &str)> {
        let mut fields = line.splitn(3, ':');
        let (_, controllers, path) = (fields.next()?, fields.next()?, fields.next()?);
        Some((controllers, path))
    }
    let lines: Vec<_> = own.lines().filter_map(entry).collect();
    let v1 = lines
        .iter()
        .find(|(c, _)| c.split(',').any(|c| c == "memory"));
    let v2 = lines.iter().find(|(c, _)| c.is_empty());
    match (v1, v2) {
        (Some((_, path)), _) => Some((
            "sys/fs/cgroup/memory",
            ("memory.limit_in_bytes", "memory.usage_in_bytes"),
            path,
        )),
        (None, Some((_, path))) => Some(("sys/fs/cgroup", ("memory.max", "memory.current"), path)),
        (None, None) => None,
    }
}

/// Limit less usage of one cgroup folder; `None` where it has no limit (v2
/// "max") or the files are not there (a cgroup namespace hides the parents).
fn cgroup_files_room(dir: &Path, (limit, usage): (&str, &str)) -> Option<usize> {
    let number = |name: &str| -> Option<usize> {
        std::fs::read_to_string(dir.join(name))
            .ok()?
            .trim()
            .parse()
            .ok()
    };
    Some(number(limit)?.saturating_sub(number(usage)?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::TempDir;

    const MIB: usize = 1 << 20;

    /// A fake root holding `files` (path, contents).
    fn tree(tag: &str, files: &[(String, String)]) -> TempDir {
        let dir = TempDir::new(&format!("budget-{tag}"));
        for (path, text) in files {
            let path = dir.path().join(path);
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(path, text).unwrap();
        }
        dir
    }

    /// The budget read from a fake root of `files`, `free_heap` bytes free in malloc.
    fn read_budget(tag: &str, files: &[(String, String)], free_heap: usize) -> Option<Budget> {
        budget_under(tree(tag, files).path(), free_heap)
    }

    fn room(mib: usize, limit: Limit) -> Option<Budget> {
        Some(Budget {
            bytes: mib * MIB,
            limit,
        })
    }

    fn meminfo(available_mib: usize) -> (String, String) {
        let kib = available_mib * 1024;
        (
            "proc/meminfo".to_string(),
            format!("MemTotal:  99999999 kB\nMemFree:  1 kB\nMemAvailable:  {kib} kB\n"),
        )
    }

    fn file(path: &str, text: &str) -> (String, String) {
        (path.to_string(), text.to_string())
    }

    /// The limit and usage files of the cgroup folder `dir` (v1 names with `v1`).
    fn cgroup(dir: &str, limit: &str, usage: &str, v1: bool) -> [(String, String); 2] {
        let (l, u) = match v1 {
            true => ("memory.limit_in_bytes", "memory.usage_in_bytes"),
            false => ("memory.max", "memory.current"),
        };
        [
            file(&format!("{dir}/{l}"), limit),
            file(&format!("{dir}/{u}"), usage),
        ]
    }

    fn mib(n: usize) -> String {
        (n * MIB).to_string()
    }

    #[test]
    fn available_alone_is_the_budget() {
        let root = tree("available", &[meminfo(20_000)]);
        let budget = budget_under(root.path(), 0).unwrap();
        assert_eq!(budget.bytes, 20_000 * MIB);
        assert_eq!(budget.limit, Limit::Available);
    }

    #[test]
    fn v1_cgroup_of_the_process_binds() {
        let own = "4:memory:/jobs/42\n3:cpu,cpuacct:/\n0::/\n";
        // The mount's root and an unrelated sibling have other numbers.
        let v1 = "sys/fs/cgroup/memory";
        let files = [
            [meminfo(20_000), file("proc/self/cgroup", own)],
            cgroup(v1, "9223372036854771712", &mib(9000), true),
            cgroup(&format!("{v1}/jobs/42"), &mib(4096), &mib(1000), true),
            cgroup(&format!("{v1}/jobs/7"), &mib(10), &mib(5), true),
        ]
        .concat();
        assert_eq!(read_budget("v1", &files, 0), room(3096, Limit::Cgroup));
    }

    #[test]
    fn v2_cgroup_parent_limit_binds_its_child() {
        let files = [meminfo(20_000), file("proc/self/cgroup", "0::/pod/app\n")];
        let files = [
            &files[..],
            &cgroup("sys/fs/cgroup/pod", &mib(2048), &mib(512), false),
            &cgroup("sys/fs/cgroup/pod/app", "max\n", &mib(500), false),
        ]
        .concat();
        assert_eq!(read_budget("v2", &files, 0), room(1536, Limit::Cgroup));
    }

    #[test]
    fn v2_without_a_limit_leaves_the_memory_available() {
        let files = [meminfo(3000), file("proc/self/cgroup", "0::/user.slice\n")];
        let limit = cgroup("sys/fs/cgroup/user.slice", "max\n", &mib(100), false);
        let files = [&files[..], &limit].concat();
        assert_eq!(
            read_budget("v2-max", &files, 0),
            room(3000, Limit::Available)
        );
    }

    fn limits(address_space: &str, data: &str) -> (String, String) {
        let row =
            |name: &str, soft: &str| format!("{name:<26}{soft:<21}unlimited            bytes\n");
        (
            "proc/self/limits".to_string(),
            format!(
                "Limit                     Soft Limit           Hard Limit           Units\n{}{}{}",
                row("Max data size", data),
                row("Max stack size", "8388608"),
                row("Max address space", address_space),
            ),
        )
    }

    fn status(vm_size_mib: usize, vm_data_mib: usize) -> (String, String) {
        let kib = |m: usize| m * 1024;
        (
            "proc/self/status".to_string(),
            format!(
                "Name:\tmcstereo\nVmPeak:\t{} kB\nVmSize:\t{} kB\nVmData:\t{} kB\n",
                kib(vm_size_mib + 50),
                kib(vm_size_mib),
                kib(vm_data_mib)
            ),
        )
    }

    /// The budget with `available_mib` available, the two rlimits' soft
    /// values, 1000 MiB mapped of which 300 MiB data, `free_heap_mib` free in malloc.
    fn under_rlimits(
        tag: &str,
        available_mib: usize,
        (address_space, data): (&str, &str),
        free_heap_mib: usize,
    ) -> Option<Budget> {
        let files = [
            meminfo(available_mib),
            limits(address_space, data),
            status(1000, 300),
        ];
        read_budget(tag, &files, free_heap_mib * MIB)
    }

    #[test]
    fn address_space_limit_less_the_mapped_space_binds() {
        let as_only = (&mib(4096)[..], "unlimited");
        let budget = under_rlimits("rlimit-as", 20_000, as_only, 0);
        assert_eq!(budget, room(3096, Limit::AddressSpace));
    }

    #[test]
    fn free_heap_counts_as_room_under_the_rlimits_only() {
        let as_only = (&mib(4096)[..], "unlimited");
        let budget = under_rlimits("free-heap", 3000, as_only, 200);
        assert_eq!(budget, room(3000, Limit::Available));
        let budget = under_rlimits("free-heap-as", 20_000, as_only, 200);
        assert_eq!(budget, room(3296, Limit::AddressSpace));
    }

    #[test]
    fn data_limit_less_the_data_mapped_binds() {
        let both = (&mib(8192)[..], &mib(2048)[..]);
        let budget = under_rlimits("rlimit-data", 20_000, both, 0);
        assert_eq!(budget, room(1748, Limit::Data));
    }

    #[test]
    fn unlimited_rlimits_and_no_files_give_no_budget() {
        let root = tree(
            "none",
            &[limits("unlimited", "unlimited"), status(1000, 300)],
        );
        assert_eq!(budget_under(root.path(), 0), None);
    }

    #[test]
    fn this_process_has_a_budget() {
        assert!(budget().is_some_and(|b| b.bytes > 0));
    }
}
