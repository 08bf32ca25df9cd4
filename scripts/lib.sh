# Sourced by the scripts: what they would otherwise each repeat, so that they build, parse their options and
# supervise their processes the same way.
#
# The one release build that they, the test suite and the README's commands share: the same packages and,
# through workspace-hack/, the same features of every dependency each time, so that no command rebuilds the
# dependencies that another built (tests/tests/build_once.rs checks it).
build_release() {
    check_build_disk
    cargo build --release --locked --workspace --bins
}

# A release build from nothing, with the tests, fills about 5 GiB of the target directory; a linker that runs out
# of disk on the way dies with a bus error that names nothing. Say it before the build starts.
check_build_disk() {
    local dir=${CARGO_TARGET_DIR:-target} need_gib=1 probe free_kib
    [[ -d $dir/release/deps ]] || need_gib=6
    probe=$dir
    while [[ ! -e $probe ]]; do probe=$(dirname "$probe"); done
    free_kib=$(df -Pk "$probe" | awk 'NR == 2 { print $4 }')
    if (( free_kib < need_gib * 1024 * 1024 )); then
        echo "$script_name: $((free_kib / 1024)) MiB free on the disk of $dir, and the build needs about $need_gib GiB;" \
            "free some space there, or set CARGO_TARGET_DIR to a directory on a disk with room" >&2
        exit 1
    fi
}

# Where build_release puts the binaries: cargo's target directory, CARGO_TARGET_DIR when it is set.
release_dir() {
    echo "${CARGO_TARGET_DIR:-target}/release"
}

# The name the script's messages start with.
script_name=${0##*/}

# A non-interactive shell's background job (`scripts/train.sh &` in a script, `nohup ... &`) starts with SIGINT
# ignored, and bash cannot trap a signal that was ignored on entry: a `kill -INT` of the script would be lost, and
# with it the stop that writes the checkpoint. A script that traps SIGINT calls this first: it runs itself again,
# once, with SIGINT at its default action (the same pid).
restore_sigint() {
    if [[ -n "${MANEUVERNET_SIGINT_RESTORED:-}" ]]; then
        # This is the second run; a script it starts decides for itself.
        unset MANEUVERNET_SIGINT_RESTORED
    elif [[ "$(trap -p INT)" == "trap -- '' SIGINT" ]]; then
        MANEUVERNET_SIGINT_RESTORED=1 exec env --default-signal=INT "$BASH" "$PWD/scripts/$script_name" "$@"
    fi
}

# A wrong command line: the message, and exit status 2.
usage_error() {
    echo "$script_name: $*" >&2
    exit 2
}

# The controller argument of eval.sh and robustness.sh: exits 2 with what is wrong unless TARGET is 'classical',
# a run directory with its policy or a policy file.
check_controller_target() {
    local target=$1
    local hint="a run's snapshots are RUN_DIR/policies/*.safetensors, its chosen policy RUN_DIR/selected"
    if [[ "$target" == classical || -f "$target" ]]; then
        return 0
    elif [[ -d "$target" ]]; then
        [[ -f "$target/policy.safetensors" ]] || usage_error "no policy.safetensors in the run directory $target ($hint)"
    elif [[ -e "$target" ]]; then
        usage_error "'$target' is neither 'classical', a run directory nor a policy file"
    else
        usage_error "'$target' does not exist: give 'classical', a run directory or a policy file ($hint)"
    fi
}

# In an option loop, `need_value WHAT "$@"` exits 2 naming the option ($1) unless a value follows it.
need_value() {
    local what=$1
    shift
    [[ $# -ge 2 ]] || usage_error "$1 needs $what"
}

# `bar` when stderr is a terminal the process can draw on, `lines` otherwise (a pipe, a file, CI): the value of
# the processes' --progress.
progress_mode() {
    if [[ -t 2 ]] && { : > /dev/tty; } 2> /dev/null; then echo bar; else echo lines; fi
}

# Supervision of the processes a script started. The caller declares `declare -A status=()`; `supervise PID...`
# waits until each has ended, sets status[PID] to its exit status and calls the caller's `on_exit PID STATUS`
# after each end. A trapped signal interrupts a wait, which then goes on. Once the caller sets `resend_signal`
# (when it stops them), that signal goes again every half second to those still running: a process that had not
# installed its handler yet when the first one came (a shell's background job starts with SIGINT ignored) would
# otherwise never see it, and a second one changes nothing for a process that did. At each of these ticks (and
# when `wait -n` knows none of them) a process found gone is taken as ended too: bash can reap a child that a
# signal ended before its exec, while a trap ran, and then never report it to `wait -n`; its status is then
# the signal's.
supervise() {
    local pid rc done_pid running ticker="" again
    while [[ ${#status[@]} -lt $# ]]; do
        running=()
        for pid in "$@"; do [[ -z "${status[$pid]+x}" ]] && running+=("$pid"); done
        if [[ -n "${resend_signal:-}" && -z "$ticker" ]]; then
            sleep 0.5 &
            ticker=$!
        fi
        done_pid=""
        wait -n -p done_pid "${running[@]}" ${ticker:+"$ticker"} 2> /dev/null
        rc=$?
        local ticked=""
        [[ -n "$ticker" && ${done_pid:-} == "$ticker" ]] && ticked=1
        if [[ -n $ticked || ( -z "${done_pid:-}" && $rc -eq 127 ) ]]; then
            [[ -n $ticked ]] && ticker=""
            for pid in "${running[@]}"; do
                kill -0 "$pid" 2> /dev/null && continue
                status_again "$pid"
                status[$pid]=$again
                on_exit "$pid" "$again"
            done
            [[ -n "${resend_signal:-}" ]] && signal_running "$resend_signal" "${running[@]}"
            continue
        fi
        [[ -z "${done_pid:-}" ]] && continue
        if (( rc < 0 )); then
            status_again "$done_pid"
            rc=$again
        fi
        status[$done_pid]=$rc
        on_exit "$done_pid" "$rc"
    done
    if [[ -n "$ticker" ]]; then
        kill "$ticker" 2> /dev/null
        wait "$ticker" 2> /dev/null
    fi
    return 0
}

# The exit status of a child that ended, asked again of bash: `wait -n` can give -1 for one that ended while a
# trap ran (bash 5.2), or not report it at all. One whose status bash lost counts as ended by the signal it was
# sent (`resend_signal`), SIGINT's when none. Sets `again` (a `$(...)` would run in a subshell, which has no
# children to wait for).
status_again() {
    wait "$1" 2> /dev/null
    again=$?
    if (( again < 0 || again == 127 )); then again=$(( 128 + $(kill -l "${resend_signal:-INT}") )); fi
}

# Whether PID has not ended yet (no status[PID]).
still_running() {
    [[ -z "${status[$1]+x}" ]]
}

# `signal_running SIGNAL PID...`: the signal to those of the processes that are still running.
signal_running() {
    local signal=$1 pid
    shift
    for pid in "$@"; do
        [[ -n "$pid" ]] && still_running "$pid" && kill "-$signal" "$pid" 2>/dev/null
    done
    return 0
}

# The size in bytes of a log (0 when there is none yet): where a process's lines of this run will start.
log_size() {
    stat -c %s "$1" 2> /dev/null || echo 0
}

# `log_part LOG START`: what LOG holds after its first START bytes.
log_part() {
    tail -c "+$(( $2 + 1 ))" "$1" 2> /dev/null
}

# `log_end LOG START`: the end of a failed process's part of LOG, what a person needs to see: from its last
# error line on (at most 20 lines, without blank lines and a backtrace), or its last 10 lines when it printed none.
log_end() {
    log_part "$1" "$2" | awk '
        /^Stack backtrace:/ { skip = 1 }
        /^(Error|error)[: ]|: error: / { start = NR + 0; skip = 0 }
        !skip && NF { n++; line[n] = $0; at[n] = NR }
        END {
            first = n - 9
            for (i = 1; i <= n; i++) if (start && at[i] >= start) { first = i; break }
            if (first < 1) first = 1
            for (i = first; i <= n && i < first + 20; i++) print line[i]
        }'
}

# Runs scripts/eval.sh with the remaining arguments, its table into LOG and its progress lines (SR so far) on
# stderr under [LABEL]; returns eval.sh's status. The scripts that evaluate many times call it.
eval_labelled() {
    local label="$1" log="$2"
    shift 2
    scripts/eval.sh "$@" 2>&1 > "$log" < /dev/null \
        | grep --line-buffered -vE '^ *(Compiling|Finished) |^eval.sh: building' \
        | sed -u "s/^/  [$label] /" >&2
    return "${PIPESTATUS[0]}"
}
