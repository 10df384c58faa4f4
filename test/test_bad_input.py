"""
The error contract at every entry point: bad input gives one line naming it, exit 2, no traceback.

Every case runs the real entry point (the installed node executables, the installed command-line
tools, ``python -m`` for the training, sweep and report modules) as a process on its own ROS
domain, all at once; each test then checks one case: the exit status, that no traceback was
printed, that exactly one error line was printed and that it names the value at fault, and for
``sspg_bag_recover`` that the refused file is still there, unchanged.
"""

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
import subprocess
import sys

from harness import next_domain, ros_env
import pytest
from rclpy.serialization import serialize_message
from sspg_ros.data.bag.rosbag2 import TopicInfo
from sspg_ros.data.bag.writer import BagWriter
from std_msgs.msg import String
import torch

SWEEP, REPORT = 'python -m sspg_ros.research.sweep', 'python -m sspg_ros.research.report'


def _files(root: Path) -> dict[str, Path]:
    """Make the bad inputs: a text file, an empty file, a full directory, a cut bag, bad YAML."""
    root.mkdir(parents=True, exist_ok=True)
    (root / 'notes.txt').write_text('notes\n')
    (root / 'empty.mcap').write_bytes(b'')
    (root / 'full').mkdir(exist_ok=True)
    (root / 'full' / 'x').write_text('x')
    (root / 'bad.yaml').write_text('a: [1,\n')
    w = BagWriter(root / 'cut')
    w.add_topic(TopicInfo('/t', 'std_msgs/msg/String', []))
    for i in range(200):
        w.write('/t', serialize_message(String(data='x' * 100)), (i + 1) * 1000, 0)
    w.close()
    cut = next((root / 'cut').glob('*.mcap'))
    cut.write_bytes(cut.read_bytes()[: cut.stat().st_size // 2])  # a killed recorder's file
    return {'notes': root / 'notes.txt', 'empty': root / 'empty.mcap', 'full': root / 'full',
            'bad_yaml': root / 'bad.yaml', 'cut': cut}


def _cases(f: dict[str, Path]) -> dict[str, tuple[list[str], dict, str]]:
    """Case id -> (command: an executable name or 'python -m ...', env overrides, must name)."""
    notes, full = str(f['notes']), str(f['full'])
    node = {
        'sim_bridge_unknown_env': (['sim_bridge', '-p', 'env:=NoSuchEnv-v9'], {},
                                   "'NoSuchEnv-v9'"),
        'sim_bridge_pixels_on_hopper': (['sim_bridge', '-p', 'observation:=pixels'], {},
                                        'observation=pixels'),
        'sim_bridge_pixels_without_gl': (
            ['sim_bridge', '-p', 'env:=dmc:cartpole-balance', '-p', 'observation:=pixels'],
            {'MUJOCO_GL': 'disable'}, "MUJOCO_GL='disable'"),
        'recorder_compression': (['recorder', '-p', 'compression:=lz4', '-p',
                                  f'output:={f["full"].parent / "never"}'], {},
                                 "compression='lz4'"),
        'recorder_output_file': (['recorder', '-p', f'output:={notes}'], {}, notes),
        'recorder_output_full_dir': (['recorder', '-p', f'output:={full}'], {}, full),
        'recorder_output_uncreatable': (['recorder', '-p', 'output:=/proc/nope/bag'], {},
                                        '/proc/nope/bag'),
        'trainer_out_file': (['trainer_node', '-p', f'out:={notes}'], {}, f"out='{notes}'"),
        'trainer_out_empty': (['trainer_node', '-p', "out:=''"], {}, "out=''"),
        'policy_params_file': (['policy_node', '--params-file', '/nonexistent.yaml'], {},
                               '/nonexistent.yaml'),
        'policy_qos_override': (
            ['policy_node', '-p', 'qos_overrides./action.publisher.reliability:=bogus'], {},
            "qos_overrides./action.publisher.reliability='bogus'"),
        'player_text_file': (['player', '-p', f'bag:={notes}'], {}, 'not an MCAP file'),
        'player_cut_bag': (['player', '-p', f'bag:={f["cut"].parent}'], {},
                           f'{f["cut"]}: an MCAP file without its footer'),
        'player_no_bag': (['player'], {}, "bag=''"),
    }
    if not torch.cuda.is_available():
        node['trainer_device_cuda'] = (['trainer_node', '-p', 'device:=cuda'], {},
                                       "device='cuda'")
    cases = {k: ([v[0][0], '--ros-args', *v[0][1:]], v[1], v[2]) for k, v in node.items()}
    cases.update({
        'recover_text_file': (['sspg_bag_recover', notes], {}, f'{notes}: not an MCAP file'),
        'recover_empty_file': (['sspg_bag_recover', str(f['empty'])], {}, 'empty (0 bytes)'),
        'recover_missing': (['sspg_bag_recover', '/nonexistent'], {}, '/nonexistent'),
        'evaluate_out_file': (['evaluate', '--bag', full, '--checkpoint', full, '--out', notes],
                              {}, f"--out='{notes}'"),
        'evaluate_negative_episodes': (['evaluate', '--bag', full, '--checkpoint', full,
                                        '--max-episodes', '-1'], {}, "'-1': must be >= 0"),
        'evaluate_missing_bag': (['evaluate', '--bag', '/nonexistent', '--checkpoint', full],
                                 {}, '/nonexistent'),
        'train_out_file': (['python -m sspg_ros.train', '--out', notes], {}, notes),
        'train_fresh_out_file': (['python -m sspg_ros.train', '--fresh', '--out', notes], {},
                                 notes),
        'train_out_empty': (['python -m sspg_ros.train', '--out', ''], {}, "''"),
        'train_bad_yaml': (['python -m sspg_ros.train', '--config', str(f['bad_yaml']),
                            '--out', full], {}, str(f['bad_yaml'])),
        'sweep_bad_yaml': ([SWEEP, str(f['bad_yaml']), '--list'], {}, str(f['bad_yaml'])),
        'sweep_missing': ([SWEEP, '/nonexistent.yaml', '--list'], {}, '/nonexistent.yaml'),
        'report_not_a_sweep': ([REPORT, full, '--out', full + '/r'], {}, full),
        'report_missing_experiment': ([REPORT, full, '--out', full + '/r', '--experiment',
                                       '/nonexistent.yaml'], {}, '/nonexistent.yaml'),
    })
    return cases


def _run(install: Path, command: list[str], env: dict, cwd: Path) -> subprocess.CompletedProcess:
    head = command[0]
    if head.startswith('python -m '):
        argv = [sys.executable, '-m', head.split()[-1], *command[1:]]
    else:
        argv = [str(install / 'lib' / 'sspg_ros' / head), *command[1:]]
    return subprocess.run(argv, env=dict(ros_env(install, next_domain()), **env), cwd=cwd,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope='module')
def results(install, tmp_path_factory):
    """Run every case at once; return {case: (completed process, must name, files before)}."""
    root = tmp_path_factory.mktemp('bad_input')
    files = _files(root / 'inputs')
    cases = _cases(files)
    before = {p: p.read_bytes() for p in (files['notes'], files['empty'])}
    with ThreadPoolExecutor(max_workers=6) as pool:
        futures = {k: pool.submit(_run, install, cmd, env, root) for k, (cmd, env, _) in
                   cases.items()}
        done = {k: (f.result(), cases[k][2]) for k, f in futures.items()}
    return done, before


CASES = sorted(_cases({k: Path(f'/{k}') for k in ('notes', 'empty', 'full', 'bad_yaml', 'cut')}))


@pytest.mark.parametrize('case', CASES)
def test_bad_input_gives_one_line_and_exit_2(results, case):
    done, before = results
    proc, must_name = done[case]
    out = proc.stdout + proc.stderr
    assert 'Traceback' not in out, f'{case}:\n{out}'
    assert proc.returncode == 2, f'{case}: exit {proc.returncode}\n{out}'
    errors = [ln for ln in out.splitlines() if '[ERROR]' in ln or ': error:' in ln
              or ln.startswith('sspg_bag_recover:')]
    assert len(errors) == 1, f'{case}: expected one error line, got:\n{out}'
    assert must_name in errors[0], f'{case}: {errors[0]!r} does not name {must_name!r}'
    for path, data in before.items():  # sspg_bag_recover left what it refused as it was
        assert path.exists() and path.read_bytes() == data, f'{case}: {path} was changed'
