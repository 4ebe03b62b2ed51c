"""The reference cases of ../shared/data/README.md, reproduced against evo 1.38.1.

Two sources of truth, both from evo 1.38.1 (``evo_ape``/``evo_rpe``, max time diff 0.01 s):
``README`` = the rounded numbers printed in ../shared/data/README.md (checked to their last
printed digit), and ``EVO`` = the same commands' full-precision statistics, taken from
``--save_results`` zips of evo 1.38.1 installed in a throwaway venv on this machine (checked to
1e-6 relative, every statistic).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from vslam.cli.main import main
from vslam.io.trajectories import read_trajectory
from vslam.metrics import AssociationSettings, MetricResult, ape, rpe

pytestmark = pytest.mark.shared

IDX = AssociationSettings(method="index")  # evo pairs KITTI files (no stamps) by index

# The evo 1.38.1 command behind each key (run in ../shared/data/trajectories; K = kitti
# KITTI_00_gt.txt KITTI_00_ORB.txt, F = tum fr2_desk_groundtruth.txt fr2_desk_ORB.txt):
EVO_COMMANDS = {
    "kitti_ape_orb": "evo_ape K -a",
    "kitti_ape_sptam": "evo_ape kitti KITTI_00_gt.txt KITTI_00_SPTAM.txt -a",
    "kitti_ape_rotdeg": "evo_ape K -a --pose_relation angle_deg",
    "kitti_rpe_10m": "evo_rpe K -a --delta 10 --delta_unit m",
    "kitti_rpe_1f_rotdeg": "evo_rpe K --delta 1 --delta_unit f --pose_relation angle_deg",
    "fr2_ape": "evo_ape F -a",
    "fr2_rpe_1m": "evo_rpe F -a --delta 1 --delta_unit m",
    "fr2_kf_mono_sim3": "evo_ape tum fr2_desk_groundtruth.txt fr2_desk_ORB_kf_mono.txt -as",
    "bag_sim3": "evo_ape bag ROS_example.bag groundtruth ORB-SLAM -as",
    "mcap_se3": "evo_ape mcap nav2_turtlebot.mcap /odom /amcl_pose -a",
    "kitti_rpe_10m_all": "evo_rpe K -a --delta 10 --delta_unit m --all_pairs",
    "fr2_ape_interp": "evo_ape F -a --sync_method interpolation",
    "fr2_kf_n50_rotdeg": "evo_ape tum fr2_desk_groundtruth.txt fr2_desk_ORB_kf_mono.txt -as "
                         "--n_to_align 50 --pose_relation angle_deg",
    "fr2_rpe_5deg_rotrad": "evo_rpe F -a --delta 5 --delta_unit d --pose_relation angle_rad",
    "fr2_origin_full": "evo_ape F --align_origin --pose_relation full",
    "kitti_scale_only": "evo_ape K -s",
    "fr2_offset": "evo_ape F -a --t_offset 0.005 --t_max_diff 0.02",
    "kitti_ape_full": "evo_ape K -a --pose_relation full",
    "kitti_rpe_10m_rotpart": "evo_rpe K -a --delta 10 --delta_unit m --pose_relation rot_part",
    "kitti_ape_rotpart": "evo_ape K -a --pose_relation rot_part",
    "kitti_rpe_100f_full": "evo_rpe K -a --delta 100 --delta_unit f --pose_relation full",
    "kitti_rpe_5deg": "evo_rpe K -a --delta 5 --delta_unit d --pose_relation angle_deg",
    "kitti_rpe_10deg_all": "evo_rpe K -a --delta 10 --delta_unit d --pose_relation angle_deg "
                           "--all_pairs",
}

# evo 1.38.1 full precision: rmse, mean, median, std, min, max, sse, pairs.
EVO: dict[str, dict[str, float]] = {
    "kitti_ape_orb": dict(rmse=1.303449714565045, mean=1.1569971285389946,
                          median=1.0656247695558074, std=0.6002822693968386,
                          min=0.06931322021483205, max=3.587949120678975,
                          sse=7715.073440293025, pairs=4541),
    "kitti_ape_sptam": dict(rmse=3.7384879075826025, mean=3.4909766330848586,
                            median=3.642584641743261, std=1.3376748418045574,
                            min=0.6947873474062781, max=7.7689774065712776,
                            sse=63466.341223376854, pairs=4541),
    "kitti_ape_rotdeg": dict(rmse=0.7563005166348626, mean=0.616516410542397,
                             median=0.527891364129722, std=0.43806162465351683,
                             min=0.11281953643424908, max=6.7525844536563655,
                             sse=2597.4087309096694, pairs=4541),
    "kitti_rpe_10m": dict(rmse=0.23676346946465196, mean=0.17230091749993567,
                          median=0.1384879483590647, std=0.16238637350966226,
                          min=0.02532271966080505, max=1.3313924766703449,
                          sse=19.84415692742047, pairs=354),
    "kitti_rpe_1f_rotdeg": dict(rmse=0.11497352125979227, mean=0.059583454923114204,
                                median=0.04107440527534105, std=0.09832966231153813,
                                min=0.0022435537758804243, max=2.196615406942412,
                                sse=60.01385408257661, pairs=4540),
    "fr2_ape": dict(rmse=0.008118977562045396, mean=0.007491776870216619,
                    median=0.0074146298293173854, std=0.0031290695070394156,
                    min=0.00034963619840638655, max=0.024299593694385224,
                    sse=0.14330528992361463, pairs=2174),
    "fr2_rpe_1m": dict(rmse=0.011671538090785659, mean=0.010632208676523055,
                       median=0.00994371338847991, std=0.004814658873017734,
                       min=0.00310705279197845, max=0.021934022368234662,
                       sse=0.0025882712266885504, pairs=19),
    "fr2_kf_mono_sim3": dict(rmse=0.007729264783424151, mean=0.007103615951625692,
                             median=0.007099822211334254, std=0.0030463378840978545,
                             min=0.0012163596984312152, max=0.015688557595242313,
                             sse=0.007049501022889132, pairs=118, scale=2.2280217535893296),
    "bag_sim3": dict(rmse=5.404706518895514, mean=4.836810599831172, median=4.621377381783068,
                     std=2.411662450831893, min=0.5792676647749977, max=11.227140997422875,
                     sse=74487.67401624875, pairs=2550, scale=1.0286988616535362),
    "mcap_se3": dict(rmse=0.5123009339164919, mean=0.4413792549469496,
                     median=0.4986645056913907, std=0.26007037546438366,
                     min=0.015843835946572, max=0.8523493076762362, sse=21.783536492011912,
                     pairs=83),
    # beyond the README (same evo, more options): all pairs, interpolation, n_to_align,
    # angle deltas, origin alignment, full / rot_part relations, scale only, time offset.
    "kitti_rpe_10m_all": dict(rmse=0.2307640486859624, mean=0.17238539802841174,
                              median=0.13571055541063426, std=0.15341225737379424,
                              min=0.012510485837291124, max=1.8920603317861717,
                              sse=241.39152527019343, pairs=4533),
    "fr2_ape_interp": dict(rmse=0.00809919002601723, mean=0.007475952573486889,
                           median=0.0073988368809279744, std=0.0031156078374069657,
                           min=0.0003442925108424527, max=0.024532852059361197,
                           sse=0.14260761511456535, pairs=2174),
    "fr2_kf_n50_rotdeg": dict(rmse=0.9866004090709285, mean=0.9541412918477656,
                              median=0.982479945697502, std=0.25098757413465855,
                              min=0.3675533463471483, max=1.4700450016966438,
                              sse=114.85888332711298, pairs=118, scale=2.2310081210154555),
    "fr2_rpe_5deg_rotrad": dict(rmse=0.007434204810927969, mean=0.0064111475872651045,
                                median=0.005652377698328123, std=0.003763587090148095,
                                min=0.0005488562824463882, max=0.020950959941188275,
                                sse=0.009229655995527702, pairs=167),
    "fr2_origin_full": dict(rmse=0.052488234493583176, mean=0.04537824450806041,
                            median=0.0411490921218055, std=0.026378583844097074,
                            max=0.1105657988510547, sse=5.989402088790836, pairs=2174),
    "kitti_scale_only": dict(rmse=7.380185517359466, mean=6.633520756181961,
                             median=6.349553443137063, std=3.2347396569037055,
                             max=13.109253492904802, sse=247335.2748869872, pairs=4541),
    "fr2_offset": dict(rmse=0.0082577058899435, mean=0.007624939685990513,
                       median=0.00753853463705834, std=0.003170173709722305,
                       min=0.00048280329248073, max=0.025644083719820167,
                       sse=0.15179028681326168, pairs=2226),
    "kitti_ape_full": dict(rmse=1.303583317811911, mean=1.1571941294073973,
                           median=1.065759619261791, std=0.6001926468581275,
                           min=0.0736828394330692, max=3.5881789209708232,
                           sse=7716.65510727437, pairs=4541),
    "kitti_rpe_10m_rotpart": dict(rmse=0.016144317311334703, mean=0.005826737344243051,
                                  median=0.002232216543610989, std=0.015056165294332579,
                                  min=0.00017335183735001184, max=0.15299702743742302,
                                  sse=0.09226619943296774, pairs=354),
    "kitti_ape_rotpart": dict(rmse=0.018665248106653327, mean=0.015216891936916676,
                              median=0.013029728775198948, std=0.010809148285740465,
                              min=0.0027846883746997634, max=0.1665754553335001,
                              sse=1.5820457419353655, pairs=4541),
    "kitti_rpe_100f_full": dict(rmse=1.0533408231331254, mean=0.9169037773764772,
                                median=0.863375443769146, std=0.5184730973845388,
                                min=0.22566809966224313, max=2.9496388715551585,
                                sse=49.92871003554465, pairs=45),
    "kitti_rpe_10deg_all": dict(rmse=0.8877874246183796, mean=0.6644610328919697,
                                median=0.5832811374766522, std=0.5887767378885409,
                                min=0.009088411284021467, max=7.796504679593284,
                                sse=99662.86718870583, pairs=126449),
    "kitti_rpe_5deg": dict(rmse=0.47411028102174785, mean=0.18673050559816734,
                           median=0.10186581206049788, std=0.4357892573820212,
                           min=0.008940119872926275, max=6.0651091269244635,
                           sse=129.92316285376097, pairs=578),
}

# ../shared/data/README.md table (rmse and the extras it prints).
README: dict[str, dict[str, float]] = {
    "kitti_ape_orb": dict(rmse=1.303450, mean=1.156997, max=3.587949, pairs=4541),
    "kitti_ape_sptam": dict(rmse=3.738488),
    "kitti_ape_rotdeg": dict(rmse=0.756301),
    "kitti_rpe_10m": dict(rmse=0.236763, pairs=354),
    "kitti_rpe_1f_rotdeg": dict(rmse=0.114974),
    "fr2_ape": dict(rmse=0.008119, pairs=2174),
    "fr2_rpe_1m": dict(rmse=0.011672),
    "fr2_kf_mono_sim3": dict(rmse=0.007729, pairs=118),
    "bag_sim3": dict(rmse=5.404707, pairs=2550),
    "mcap_se3": dict(rmse=0.512301),
}

T = "trajectories/"


@functools.cache
def _read(uri: str) -> Any:
    """Read each reference file once per session (trajectories are never mutated)."""
    return read_trajectory(uri)


def _cases(d: Path) -> dict[str, Callable[[], MetricResult]]:
    def r(name: str) -> Any:
        return _read(f"{d / T}/{name}")

    gt, orb = "KITTI_00_gt.txt", "KITTI_00_ORB.txt"
    fgt, forb, fkf = "fr2_desk_groundtruth.txt", "fr2_desk_ORB.txt", "fr2_desk_ORB_kf_mono.txt"
    return {
        "kitti_ape_orb": lambda: ape(r(gt), r(orb), align="se3", association=IDX),
        "kitti_ape_sptam": lambda: ape(r(gt), r("KITTI_00_SPTAM.txt"), align="se3",
                                       association=IDX),
        "kitti_ape_rotdeg": lambda: ape(r(gt), r(orb), align="se3", relation="rot-deg",
                                        association=IDX),
        "kitti_rpe_10m": lambda: rpe(r(gt), r(orb), align="se3", delta=10, unit="m",
                                     association=IDX),
        "kitti_rpe_1f_rotdeg": lambda: rpe(r(gt), r(orb), delta=1, unit="frames",
                                           relation="rot-deg", association=IDX),
        "fr2_ape": lambda: ape(r(fgt), r(forb), align="se3"),
        "fr2_rpe_1m": lambda: rpe(r(fgt), r(forb), align="se3", delta=1, unit="m"),
        "fr2_kf_mono_sim3": lambda: ape(r(fgt), r(fkf), align="sim3"),
        "bag_sim3": lambda: ape(r("ROS_example.bag#groundtruth"), r("ROS_example.bag#ORB-SLAM"),
                                align="sim3"),
        "mcap_se3": lambda: ape(r("nav2_turtlebot.mcap#/odom"),
                                r("nav2_turtlebot.mcap#/amcl_pose"), align="se3"),
        "kitti_rpe_10m_all": lambda: rpe(r(gt), r(orb), align="se3", delta=10, unit="m",
                                         all_pairs=True, association=IDX),
        "fr2_ape_interp": lambda: ape(r(fgt), r(forb), align="se3",
                                      association=AssociationSettings(method="interpolate")),
        "fr2_kf_n50_rotdeg": lambda: ape(r(fgt), r(fkf), align="sim3", n_to_align=50,
                                         relation="rot-deg"),
        "fr2_rpe_5deg_rotrad": lambda: rpe(r(fgt), r(forb), align="se3", delta=5, unit="deg",
                                           relation="rot-rad"),
        "fr2_origin_full": lambda: ape(r(fgt), r(forb), align="origin", relation="full"),
        "kitti_scale_only": lambda: ape(r(gt), r(orb), align="scale", association=IDX),
        "kitti_ape_full": lambda: ape(r(gt), r(orb), align="se3", relation="full",
                                      association=IDX),
        "kitti_rpe_10m_rotpart": lambda: rpe(r(gt), r(orb), align="se3", delta=10, unit="m",
                                             relation="rot-part", association=IDX),
        "kitti_ape_rotpart": lambda: ape(r(gt), r(orb), align="se3", relation="rot-part",
                                         association=IDX),
        "kitti_rpe_100f_full": lambda: rpe(r(gt), r(orb), align="se3", delta=100,
                                           unit="frames", relation="full", association=IDX),
        "kitti_rpe_10deg_all": lambda: rpe(r(gt), r(orb), align="se3", delta=10, unit="deg",
                                           relation="rot-deg", all_pairs=True, association=IDX),
        "kitti_rpe_5deg": lambda: rpe(r(gt), r(orb), align="se3", delta=5, unit="deg",
                                      relation="rot-deg", association=IDX),
        "fr2_offset": lambda: ape(r(fgt), r(forb), align="se3", association=AssociationSettings(
            max_diff=0.02, t_offset=0.005)),
    }


@pytest.mark.parametrize("case", sorted(EVO))
def test_equals_evo_full_precision(shared_data: Path, case: str) -> None:
    """Every statistic within 1e-6 relative of evo 1.38.1's full-precision output."""
    res = _cases(shared_data)[case]()
    got = res.to_json()
    for key, want in EVO[case].items():
        if key == "pairs":
            assert got["pairs"] == want
        else:
            assert got[key] == pytest.approx(want, rel=1e-6), key


@pytest.mark.parametrize("case", sorted(README))
def test_equals_readme_table(shared_data: Path, case: str) -> None:
    """The README's printed numbers, to their last printed (6th) decimal."""
    got = _cases(shared_data)[case]().to_json()
    for key, want in README[case].items():
        if key == "pairs":
            assert got["pairs"] == want
        else:
            assert round(got[key], 6) == pytest.approx(want, abs=1e-12), key


def test_cli_reproduces_readme_commands(shared_data: Path, tmp_path: Path) -> None:
    """The CLI (auto-detected formats, KITTI paired by index) gives evo's numbers."""
    import json

    d = shared_data / T
    runs = {
        "kitti_rpe_10m": ["rpe", f"{d}/KITTI_00_gt.txt", f"{d}/KITTI_00_ORB.txt", "--align",
                          "se3", "--delta", "10", "--unit", "m"],
        "fr2_kf_mono_sim3": ["ape", f"{d}/fr2_desk_groundtruth.txt",
                             f"{d}/fr2_desk_ORB_kf_mono.txt", "--align", "sim3"],
        "bag_sim3": ["ape", f"bag:{d}/ROS_example.bag#groundtruth",
                     f"bag:{d}/ROS_example.bag#ORB-SLAM", "--align", "sim3"],
        "mcap_se3": ["ape", f"{d}/nav2_turtlebot.mcap#/odom",
                     f"{d}/nav2_turtlebot.mcap#/amcl_pose", "--align", "se3"],
    }
    for case, argv in runs.items():
        out = tmp_path / f"{case}.json"
        assert main(["eval", *argv, "--json", str(out)]) == 0
        got = json.loads(out.read_text())
        assert got["rmse"] == pytest.approx(EVO[case]["rmse"], rel=1e-6)
        assert got["pairs"] == EVO[case]["pairs"]
