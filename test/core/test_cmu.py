# Copyright 2026 The mcis_ros authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
ASF/AMC parsing and CMU retargeting, checked against the raw salsa files and their README.

The raw files live in ``<repo>/../shared/data/cmu_mocap/asfamc`` (beside the clone in CI);
tests that read them are skipped when that folder is absent. The malformed-file tests use
tiny files written here and always run.
"""

from pathlib import Path

from mcis_ros.core.motion import asf_amc, cmu
from mcis_ros.core.motion.asf_amc import CMU_UNIT_TO_M, MocapFormatError
from mcis_ros.core.motion.rotations import axis_angle_to_matrix, axis_rotation
from mcis_ros.core.motion.skeleton import JOINT_INDEX, NUM_JOINTS
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
RAW = ROOT.parent / 'shared' / 'data' / 'cmu_mocap' / 'asfamc'
needs_raw = pytest.mark.skipif(
    not (RAW / '60.asf').is_file(),
    reason=f'raw CMU salsa files not found in {RAW} (../shared beside the repo)')

LEG_JOINTS = ('pelvis', 'left_hip', 'right_hip', 'left_knee', 'right_knee', 'left_ankle',
              'right_ankle', 'left_foot', 'right_foot')
SPINE_JOINTS = ('spine1', 'spine2', 'spine3', 'neck')
ARM_JOINTS = ('left_collar', 'right_collar', 'left_shoulder', 'right_shoulder', 'left_elbow',
              'right_elbow', 'left_wrist', 'right_wrist')


def _idx(names):
    return [JOINT_INDEX[n] for n in names]


@pytest.fixture(scope='module')
def asf60():
    return asf_amc.read_asf(RAW / '60.asf')


@pytest.fixture(scope='module')
def motion60(asf60):
    return asf_amc.read_amc(RAW / '60_01.amc', asf60)


@pytest.fixture(scope='module')
def take60(asf60, motion60):
    return cmu.retarget(asf60, motion60, fps=60.0, name='cmu60')


@pytest.fixture(scope='module')
def take61():
    return cmu.load_take(RAW / '61.asf', RAW / '61_01.amc', fps=60.0, name='cmu61')


@needs_raw
def test_asf_bones_and_units(asf60):
    assert len(asf60.bones) == 31  # root + 30 bones
    assert asf60.order[0] == 'root' and sorted(asf60.order) == sorted(asf60.bones)
    # Parent-first order.
    seen = set()
    for name in asf60.order:
        assert name == 'root' or asf60.bones[name].parent in seen
        seen.add(name)
    assert asf60.root_order == ('TX', 'TY', 'TZ', 'RX', 'RY', 'RZ')
    assert np.isclose(asf60.unit_to_m, 2.54 / 45.0) and np.isclose(CMU_UNIT_TO_M, 2.54 / 45.0)
    femur = asf60.bones['lfemur']
    # 60.asf: "length 7.31159", README: metres = value * 0.056444.
    assert femur.length_m == pytest.approx(7.31159 * 0.056444, abs=2e-5)
    assert femur.length_m == pytest.approx(7.31159 * CMU_UNIT_TO_M, rel=1e-12)
    assert np.allclose(femur.direction, [0.34202, -0.939693, 0.0], atol=1e-5)
    assert np.isclose(np.linalg.norm(femur.direction), 1.0)
    assert np.allclose(femur.axis_deg, [0, 0, 20]) and femur.dofs == ('rx', 'ry', 'rz')
    assert femur.parent == 'lhipjoint' and 'ltibia' in femur.children
    assert asf60.bones['ltibia'].dofs == ('rx',) and asf60.bones['lhipjoint'].dofs == ()


@needs_raw
def test_amc_frames_and_resampling(motion60, take60):
    assert motion60['root'].shape == (2242, 6)  # README table: 60_01 has 2242 frames
    assert motion60['lfemur'].shape == (2242, 3) and motion60['ltibia'].shape == (2242, 1)
    assert 'lhipjoint' not in motion60  # no DOF
    # First frame, as written in 60_01.amc.
    assert np.allclose(motion60['root'][0], [-12.5512, 17.49, -0.592794, -95.4829, 86.4703,
                                             -103.168])
    half = cmu.resample(take60, 2)
    assert half.root_pos.shape == (1121, 3) and half.local_rot.shape == (1121, NUM_JOINTS, 3, 3)
    assert half.fps == 30.0 and half.cmu_joints.shape == (1121, NUM_JOINTS, 3)
    assert np.array_equal(half.root_pos, take60.root_pos[::2])
    assert np.array_equal(half.local_rot[-1], take60.local_rot[2240])
    with pytest.raises(ValueError):
        cmu.resample(take60, 0)


@needs_raw
def test_forward_kinematics_heights_match_the_readme(asf60, motion60, take60, take61):
    """Pelvis about 0.9 m above the floor, head of subject 60 about 1.6 m (README)."""
    _, start, end = asf_amc.forward_kinematics(asf60, motion60)
    assert np.median(start['root'][:, 1]) == pytest.approx(0.966, abs=0.01)
    assert np.median(end['head'][:, 1]) == pytest.approx(1.587, abs=0.01)  # top of CMU's head
    # The floor is y = 0: the lowest of our 22 joints (ankles, balls of the feet) is on it.
    lowest = take60.positions[..., 1].min(axis=-1)
    assert abs(np.percentile(lowest, 1)) < 0.01  # measured 0.0071
    for take, pelvis, head in ((take60, 0.966, 1.500), (take61, 0.899, 1.402)):
        pos = take.positions
        assert 0.85 < np.median(pos[:, 0, 1]) < 1.0
        assert np.median(pos[:, 0, 1]) == pytest.approx(pelvis, abs=0.01)
        # Our head joint is the top of CMU's neck (upperneck end).
        assert np.median(pos[:, JOINT_INDEX['head'], 1]) == pytest.approx(head, abs=0.01)
    # Y is up: the head is above the pelvis in every frame.
    assert np.all(take60.positions[:, 15, 1] > take60.positions[:, 0, 1] + 0.3)


@needs_raw
def test_pair_shares_one_world_frame(take60, take61):
    """Root x/z distance of 60_01/61_01: mean / min / max 0.92 / 0.43 / 2.14 m (README)."""
    assert take60.root_pos.shape == take61.root_pos.shape
    d = np.linalg.norm((take60.root_pos - take61.root_pos)[:, [0, 2]], axis=-1)
    assert d.mean() == pytest.approx(0.92, abs=0.005)
    assert d.min() == pytest.approx(0.43, abs=0.005)
    assert d.max() == pytest.approx(2.14, abs=0.005)


@needs_raw
def test_retargeting_error_per_joint(take60, take61):
    """
    Measure FK of the 22-joint pose against the CMU points each joint stands for.

    Measured on 60_01 (61_01), metres: legs, hips and pelvis 7e-16 (exact: the same bones);
    spine, neck, collars and arms mean 0.0169 (0.0134), max 0.0706 (0.0386) -- the
    lowerback bend is folded into the pelvis, so spine1 moves and the upper body moves with
    it; head mean 0.0301 (0.0278), max 0.0696 (0.0720); all 22 joints mean 0.0106 (0.0085).
    """
    for take, upper_mean, head_mean in ((take60, 0.0169, 0.0301), (take61, 0.0134, 0.0278)):
        err = np.linalg.norm(take.positions - take.cmu_joints, axis=-1)  # (T, 22)
        assert err.shape == (2242, NUM_JOINTS)
        assert err[:, _idx(LEG_JOINTS)].max() < 1e-12
        upper = err[:, _idx(SPINE_JOINTS + ARM_JOINTS)]
        assert upper.mean() == pytest.approx(upper_mean, abs=5e-4)
        assert upper.max() < 0.08
        assert err[:, JOINT_INDEX['head']].mean() == pytest.approx(head_mean, abs=5e-4)
        assert err[:, JOINT_INDEX['head']].max() < 0.08
        assert err.mean() < 0.02
    # The measured bounds, so that a regression cannot hide under the 2 cm limit.
    assert np.linalg.norm(take60.positions - take60.cmu_joints, axis=-1).mean() < 0.0107
    assert np.linalg.norm(take61.positions - take61.cmu_joints, axis=-1).mean() < 0.0086


@needs_raw
def test_retargeted_skeleton_keeps_cmu_leg_lengths(asf60, take60):
    sk = take60.skeleton
    lengths = sk.bone_lengths_m  # bone j at index j - 1
    for joint, bone in (('left_knee', 'lfemur'), ('right_knee', 'rfemur'),
                        ('left_ankle', 'ltibia'), ('right_ankle', 'rtibia'),
                        ('left_elbow', 'lhumerus'), ('left_wrist', 'lradius')):
        assert lengths[JOINT_INDEX[joint] - 1] == pytest.approx(asf60.bones[bone].length_m,
                                                                rel=1e-12)
    # Rest pose: T-pose facing +Z with the left side on +X, feet below the pelvis.
    rest = sk.rest_positions()
    assert rest[JOINT_INDEX['left_wrist'], 0] > 0.5 and rest[JOINT_INDEX['right_wrist'], 0] < -0.5
    assert rest[JOINT_INDEX['left_foot'], 2] > rest[JOINT_INDEX['left_ankle'], 2]
    assert rest[JOINT_INDEX['left_ankle'], 1] < -0.8
    # Knee hinge: the x axis of the tibia's ASF frame (rotated 20 deg about z by its axis).
    assert np.allclose(sk.hinge_axis(JOINT_INDEX['left_knee']),
                       asf60.bones['ltibia'].c_matrix[:, 0])


# --- tiny hand-written files ---------------------------------------------------------------

TINY_ASF = """# tiny test skeleton
:version 1.10
:name tiny
:units
  mass 1.0
  length 0.45
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name lfemur
     direction 0 -1 0
     length 7.0
     axis 0 0 20  XYZ
    dof rx ry rz
    limits (-160.0 20.0)
           (-70.0 70.0)
           (-60.0 70.0)
  end
  begin
     id 2
     name ltibia
     direction 0 -2 0
     length 7.0
     axis 0 0 0  XYZ
    dof rx
  end
:hierarchy
  begin
    root lfemur
    lfemur ltibia
  end
"""

TINY_AMC = """#!OML:ASF tiny.asf
:FULLY-SPECIFIED
:DEGREES
1
root 0 16 0 0 0 0
lfemur 30 0 0
ltibia 0
2
root 1 16 0 0 90 0
lfemur 0 0 0
ltibia 45
"""


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text.replace('\n', '\r\n'))  # CMU files have CRLF endings
    return path


def test_tiny_files_parse_and_follow_the_acclaim_convention(tmp_path):
    asf = asf_amc.read_asf(_write(tmp_path, 'tiny.asf', TINY_ASF))
    assert asf.order == ['root', 'lfemur', 'ltibia']
    assert asf.bones['ltibia'].length_m == pytest.approx(7.0 * CMU_UNIT_TO_M)
    assert np.allclose(asf.bones['ltibia'].direction, [0, -1, 0])  # normalised
    motion = asf_amc.read_amc(_write(tmp_path, 'tiny.amc', TINY_AMC), asf)
    rot, start, end = asf_amc.forward_kinematics(asf, motion)
    u = CMU_UNIT_TO_M
    assert np.allclose(start['root'], [[0, 16 * u, 0], [u, 16 * u, 0]])
    # Frame 1: rx = 30 deg turns the femur about its local x axis, which the ASF axis
    # (0 0 20) places at 20 deg about z in the world.
    local_x = axis_rotation('z', np.deg2rad(20.0)) @ [1.0, 0.0, 0.0]
    turn = axis_angle_to_matrix(local_x * np.deg2rad(30.0))
    knee = start['root'][0] + turn @ [0.0, -7.0 * u, 0.0]
    assert np.allclose(end['lfemur'][0], knee)
    assert np.allclose(end['ltibia'][0], knee + turn @ [0.0, -7.0 * u, 0.0])
    # Frame 2: root yaw 90 deg, knee bent 45 deg about x.
    assert np.allclose(rot['root'][1], axis_rotation('y', np.pi / 2))
    shin = axis_rotation('y', np.pi / 2) @ axis_rotation('x', np.pi / 4) @ [0, -7.0 * u, 0]
    assert np.allclose(end['ltibia'][1] - end['lfemur'][1], shin)


@pytest.mark.parametrize('amc, line, message', [
    (TINY_AMC.replace('lfemur 30 0 0', 'lknee 30 0 0'), 6, "unknown bone 'lknee'"),
    (TINY_AMC.replace('\n2\n', '\n3\n'), 8, 'frame 3 out of order, expected 2'),
    (TINY_AMC.replace('ltibia 45', 'ltibia 4x5'), 11, 'non-numeric value'),
    (TINY_AMC.replace('1\nroot', 'root'), 4, 'data before the first frame'),
], ids=['unknown-bone', 'frame-out-of-order', 'non-numeric', 'no-frame-number'])
def test_malformed_amc_names_file_and_line(tmp_path, amc, line, message):
    asf = asf_amc.read_asf(_write(tmp_path, 'tiny.asf', TINY_ASF))
    path = _write(tmp_path, 'bad.amc', amc)
    with pytest.raises(MocapFormatError) as info:
        asf_amc.read_amc(path, asf)
    assert str(info.value).startswith(f'{path}:{line}: ')
    assert message in str(info.value)


def test_amc_with_missing_or_extra_values_names_the_bone(tmp_path):
    asf = asf_amc.read_asf(_write(tmp_path, 'tiny.asf', TINY_ASF))
    path = _write(tmp_path, 'gap.amc', TINY_AMC.replace('ltibia 45\n', ''))
    with pytest.raises(MocapFormatError, match=r'gap\.amc: bone ltibia missing'):
        asf_amc.read_amc(path, asf)
    # One frame with a value too many (a ragged array, not a numpy error).
    path = _write(tmp_path, 'extra.amc', TINY_AMC.replace('ltibia 45', 'ltibia 45 1'))
    with pytest.raises(MocapFormatError, match=r'extra\.amc:11: bone ltibia has 2 values, want 1'):
        asf_amc.read_amc(path, asf)
    path = _write(tmp_path, 'root.amc', TINY_AMC.replace('root 0 16 0 0 0 0', 'root 0 16 0'))
    with pytest.raises(MocapFormatError, match=r'root\.amc:5: bone root has 3 values, want 6'):
        asf_amc.read_amc(path, asf)
    path = _write(tmp_path, 'empty.amc', ':FULLY-SPECIFIED\n:DEGREES\n')
    with pytest.raises(MocapFormatError, match=r'empty\.amc: no frames'):
        asf_amc.read_amc(path, asf)


@pytest.mark.parametrize('asf, message', [
    (TINY_ASF.replace('length 7.0\n     axis 0 0 20', 'length seven\n     axis 0 0 20'),
     ':18: malformed line'),
    (TINY_ASF.replace('lfemur ltibia', 'lfemur lshin'), ': hierarchy names unknown bone'),
    (TINY_ASF.replace('axis 0 0 20  XYZ', 'axis 0 0 20  ZYX'), ':19: axis order ZYX'),
    (TINY_ASF.replace('direction 0 -1 0', 'direction 0 0 0'), ': bone lfemur has a zero'),
    (TINY_ASF.split(':bonedata')[0], ': no :bonedata or :hierarchy section'),
], ids=['non-numeric-length', 'unknown-bone', 'axis-order', 'zero-direction', 'no-bones'])
def test_malformed_asf_names_file_and_line(tmp_path, asf, message):
    path = _write(tmp_path, 'bad.asf', asf)
    with pytest.raises(MocapFormatError) as info:
        asf_amc.read_asf(path)
    assert str(info.value).startswith(str(path))
    assert message in str(info.value)


def test_missing_files_raise_mocap_format_error(tmp_path):
    missing = tmp_path / 'nope.asf'
    with pytest.raises(MocapFormatError, match=r'nope\.asf: cannot read'):
        asf_amc.read_asf(missing)
    asf = asf_amc.read_asf(_write(tmp_path, 'tiny.asf', TINY_ASF))
    with pytest.raises(MocapFormatError, match=r'nope\.amc: cannot read'):
        asf_amc.read_amc(tmp_path / 'nope.amc', asf)
    with pytest.raises(MocapFormatError):
        cmu.load_take(missing, tmp_path / 'nope.amc')
