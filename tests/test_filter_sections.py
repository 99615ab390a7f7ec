"""FilterConfig in sections: presets that keep their meaning, flat keys deprecated, methods as data.

The hashes below were computed with the code *before* the sections existed (commit 2d5adad,
flat preset files, the METHODS table in Python): a test here fails if any preset, benchmark
method or shipped calibration changes meaning through the sectioning (or through anything
after it). A preset that is meant to change is a new version with a new id, never an edit here.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from safety_filter import CPVolumeCBFFilter, config
from safety_filter.config import (
    PRESETS,
    SECTION_OF,
    SECTION_TYPES,
    SECTIONS,
    FilterConfig,
    load_filter_config,
)

ROOT = Path(__file__).resolve().parents[1]
PRESET_FILES = sorted((ROOT / "safety_filter" / "presets").glob("*.yaml"))
FIELDS = [f.name for f in dataclasses.fields(FilterConfig)]

#: sha256 of each preset's flat ``to_dict()`` (json, sorted keys: ``agents.evaluation.provenance``),
#: the pre-sectioning values: computed with the code before the sections existed (commit 2d5adad).
PRESET_SHA256 = {
    "paper-v1": "c15b255512f423a8784d28241133b0d9bd4e692b5fa231255d78efe29c9c8d9e",
    "predictive-v1": "a69ea4617a5045f196158badccef521be215dd102d6f57b59913484f6906233e",
    "predictive-v2": "9b2dccf95832cd827bf65de6c82c8459f96477f1cec8440759b67096ed343551",
    "predictive-v3": "61ccf3b111b87eeafd69cca4fd31fee9679ff13fc5fa2d192ca4504c527a367f",
    "predictive-v4": "304c33af056d10b48e694b512ec44b7601a55fbb3cd0eb928393fe1bc119eae0",
    "recommended-v1": "f1583b2421993d65e084fd951862e3bdc55272101e9a0b07de63467bcf674432",
    "recommended-v2": "072016fcb526fbc3a037418e48eeb9141f4cc0dcea1fad0b3918ffe598ceb335",
    "recommended-v3": "3bbbf0c85a2f4c0e39808cb5c15ded406b7613a0e58832e2f3f8fd0ef5599910",
    # Added after the sections (its own value, not a pre-sectioning one).
    "recommended-v4": "393536b3b4bf31aed47a35904cbddca331ccf779c3f00523333ad6b2b7caf05e",
    "recommended-v5": "efde55ab8ea3118162a20bc4ad6d2d9a6de80b143ad03bb0516709bb2e6452d4",
    "recommended-v6": "7fa4ef0f9226d323dba739ee34dea2f241a0e228be131b60a72c3f32f2d581f4",
    "recommended-v7": "44b43bf52e89f2b158061e20a5e2473ec0f894cdec7bc9a62e9a3802fc465929",
    "recommended-v8": "5c6c5806daa130919e5dbf71639a25ac84065ca40adfaa3533cfe27f15c1a07e",
    "recommended-v9": "be424f5bbcbe17139d220d3842228c6755dffa078ae032af68aa826108f55bdc",
    "predictive-v5": "ead75569f943e538549a7c6c39147228b4690942ec57712778a681efc582a964",
    "predictive-v6": "fe9b6b8a1c6b25267a3d56623d04e76a69ed3588ea9c93a43fcc85bc5684e1b6",
    "predictive-v8": "1c52f02a63abf63785dd274fed097ec9f53d5e45e4662e49403af01049a68578",
}
#: Each benchmark method's preset id and the sha256 of its resolved config (the preset and its
#: overrides, nothing else), pre-sectioning values (commit 2d5adad).
METHOD_PRESET = {
    "recommended": "recommended-v9",  # the bare name follows the newest version
    "recommended-v1": "recommended-v1",
    "recommended-v2": "recommended-v2",
    "recommended-v3": "recommended-v3",
    "recommended-v4": "recommended-v4",
    "recommended-v5": "recommended-v5",
    "recommended-v6": "recommended-v6",
    "recommended-v7": "recommended-v7",
    "recommended-v8": "recommended-v8",
    "recommended-v9": "recommended-v9",
    "recommended-return-rows": "recommended-v3",
    "recommended-v5-split": "recommended-v5",
    "proposed": "paper-v1",
    "no-cp": "paper-v1",
    "no-volume": "paper-v1",
    "recommended-no-volume": "recommended-v1",
    "recommended-no-robust": "recommended-v1",
    "recommended-no-deadlock": "recommended-v1",
    "recommended-marginal": "recommended-v1",
    "predictive": "predictive-v8",  # the bare name follows the newest version
    "predictive-v3": "predictive-v3",
    "predictive-v4": "predictive-v4",
    "predictive-v5": "predictive-v5",
    "predictive-v6": "predictive-v6",
    "predictive-v8": "predictive-v8",
    "predictive-v5-split": "predictive-v5",
    "predictive-no-volume": "predictive-v3",
    "predictive-no-trap": "predictive-v3",
    "predictive-no-yield": "predictive-v3",
    "predictive-v2": "predictive-v2",
    "predictive-scaled-evasion": "predictive-v2",
    "predictive-v1": "predictive-v1",
    "predictive-no-fit-fallback": "predictive-v1",
    "predictive-no-gatekeeper": "predictive-v1",
    "predictive-no-evasion": "predictive-v1",
}
METHOD_SHA256 = {
    # The bare name and the pinned recommended-v3 were added after the sections: recommended
    # is recommended-v9 now, recommended-v3 has the value recommended had before.
    "recommended": "be424f5bbcbe17139d220d3842228c6755dffa078ae032af68aa826108f55bdc",
    "recommended-v3": "3bbbf0c85a2f4c0e39808cb5c15ded406b7613a0e58832e2f3f8fd0ef5599910",
    "recommended-v4": "393536b3b4bf31aed47a35904cbddca331ccf779c3f00523333ad6b2b7caf05e",
    "recommended-v1": "f1583b2421993d65e084fd951862e3bdc55272101e9a0b07de63467bcf674432",
    "recommended-v2": "072016fcb526fbc3a037418e48eeb9141f4cc0dcea1fad0b3918ffe598ceb335",
    "recommended-v5": "efde55ab8ea3118162a20bc4ad6d2d9a6de80b143ad03bb0516709bb2e6452d4",
    "recommended-v6": "7fa4ef0f9226d323dba739ee34dea2f241a0e228be131b60a72c3f32f2d581f4",
    "recommended-v7": "44b43bf52e89f2b158061e20a5e2473ec0f894cdec7bc9a62e9a3802fc465929",
    "recommended-v8": "5c6c5806daa130919e5dbf71639a25ac84065ca40adfaa3533cfe27f15c1a07e",
    "recommended-v9": "be424f5bbcbe17139d220d3842228c6755dffa078ae032af68aa826108f55bdc",
    "recommended-return-rows": "14759e1f065c14eab3b7d1e4794d9f45bf40a02cf1cffcc433f2be9077aa6fed",
    "recommended-v5-split": "d7ce78244bdcf965d748fb81f90d0c0791e5d6ae0ff2049c8c8584e9cdc08bf0",
    "proposed": "c15b255512f423a8784d28241133b0d9bd4e692b5fa231255d78efe29c9c8d9e",
    "no-cp": "77f8f56d8cd6a1020b83c26f8782cba36fb0c288ade8c2f1048482f19b752808",
    "no-volume": "72e2934c9ee7a41122c73adc62212968428b0b8feb2dcb9b53230f77ffb7b0c1",
    "recommended-no-volume": "e9f3af275ff83c23277a25b5c95a15bafda55a6cd4ebf5102ef870d918b0b406",
    "recommended-no-robust": "207e9eebbbf413b02a9da513270d74e230c3aeade44be4ce9bd7c32ca558d78f",
    "recommended-no-deadlock": "d36862271dd44c19f19f1ae9aaf918c7344e03c6df0bc849ed109f659623b07f",
    "recommended-marginal": "f6f37440f114e9d540c661094aaac213c457cbca251c375486092a85747abef3",
    "predictive": "1c52f02a63abf63785dd274fed097ec9f53d5e45e4662e49403af01049a68578",
    "predictive-v3": "61ccf3b111b87eeafd69cca4fd31fee9679ff13fc5fa2d192ca4504c527a367f",
    "predictive-v4": "304c33af056d10b48e694b512ec44b7601a55fbb3cd0eb928393fe1bc119eae0",
    "predictive-v5": "ead75569f943e538549a7c6c39147228b4690942ec57712778a681efc582a964",
    "predictive-v6": "fe9b6b8a1c6b25267a3d56623d04e76a69ed3588ea9c93a43fcc85bc5684e1b6",
    "predictive-v8": "1c52f02a63abf63785dd274fed097ec9f53d5e45e4662e49403af01049a68578",
    "predictive-v5-split": "3e10a278d03fd93fe6c8102965dd0e621fa037f6887022c0d63f51524ff3437f",
    "predictive-no-volume": "4e7b38c93d0631a07bfd167533d0f7202b03f80e703cf133911599195d3adcca",
    "predictive-no-trap": "43bda42a8f67539547f3e2981e09d1c323ed7bf0ae9e0c0f6a5a4b9bd5d135ca",
    "predictive-no-yield": "4ca9f0433553a1cbe56cb984f2388d1735cabb75df66f6fac5751dd0860b5142",
    "predictive-v2": "9b2dccf95832cd827bf65de6c82c8459f96477f1cec8440759b67096ed343551",
    "predictive-scaled-evasion": "3e8250aa778238390a947136874f060af58a303eab19003aa0d67b310f4b71db",
    "predictive-v1": "a69ea4617a5045f196158badccef521be215dd102d6f57b59913484f6906233e",
    "predictive-no-fit-fallback": "1a011b8f6490b4a1ea07289160083259983b1663c19d6511022ac3ea3a27a8e1",  # noqa: E501
    "predictive-no-gatekeeper": "0c6bfb6565cf5488e6c0538689058024b9fbf1c678fb1312b268f44330f0e756",
    "predictive-no-evasion": "816cb90f86dbca18572f01b5d9fbd828da6732fa696f930147e2a39b3dedc7f5",
}
#: What ``risknav benchmark`` records per method (``provenance``: the filter the trial builds,
#: with the benchmark's QP weight, backend and the world's calibration), in the paper world and
#: (``predictive*``) the dynamic world, with its calibration set: ``filter_config_sha256``,
#: ``calibration_fingerprint`` and ``calibration_loop``. Pre-sectioning values (commit 2d5adad).
BENCHMARK_SHA256 = {
    # recommended (now recommended-v9) and recommended-v3 (what recommended recorded before the
    # sections) were set after them.
    "recommended": "35fa7c8755e95e3ef7ed500046a2b2b53d52c8bf0825346b33e8f38993515d45",
    "recommended-v3": "f9b322f0a5e10e187cec08a56af7e67af88778d1450827371b1920a745048bee",
    "recommended-v4": "4c0cc56680f7c4f9ed88e2b10720c44df44f2ff3a69cc8010567256ed89c5a31",
    "recommended-v1": "9b2a8532bbb3cdc89f16a20e65067f1f7905afac8437183a629f92c4ed478de7",
    "recommended-v2": "4184623a7d028929c31cebbcf3970beef760490b482092bc8da266e2c2a71216",
    "recommended-v5": "ca497a6d8a057db87d9e26d346656586afe9b89af2b92104e245bedbfac7113e",
    "recommended-v6": "f5c462fd53e566fd24c161486b11d99df03a7b1f7e749ba327de81213a4df12d",
    "recommended-v7": "2655440edcace5045028a9757611d792c97aeb28608522fc363ac3fc7559d896",
    "recommended-v8": "db45cfadcd4cca784ffe66cdae652ba304f16d79c51278198eb02e924e351778",
    "recommended-v9": "35fa7c8755e95e3ef7ed500046a2b2b53d52c8bf0825346b33e8f38993515d45",
    "recommended-return-rows": "6d306feb2e54bcbe9df737b6fdd57443d4abd71312ff17dca7d51e3f4bdd46c2",
    "recommended-v5-split": "f5c462fd53e566fd24c161486b11d99df03a7b1f7e749ba327de81213a4df12d",
    "proposed": "4937e7557dca5e303dcf7532aa81cb36c0fe9d15d2f45ababc24e01eb9f801d1",
    "no-cp": "68f11bea678b87350bccbd93852ef23ddfe84f86df943a076a6291fc169a372b",
    "no-volume": "336e598640e9806404f8dd98e98c94ff5dd6b8d518fc748eb53b10b7802c5566",
    "recommended-no-volume": "e59ffc684685ed63f1f93ee773b5704674aa8b9586b6d4c6db7a7e1f69681be9",
    "recommended-no-robust": "f5b50098a5e9d62c7dc2cf7fdbd4a3bb14e404341d264b9fe3a441b6145585ab",
    "recommended-no-deadlock": "0bab5285988e99aa95e5eb906864a523a0c8b53dbc0f64993fa9081a6747cdf4",
    "recommended-marginal": "1a646ffceff0f201c02c64b8c2d8dc402baf52fce2c3a3778f33a4a87329f4bc",
    "predictive": "e5f5422b11e39cea7304aa8c5476792a2ed1fbf653c9e221d5c6aa132130482b",
    "predictive-v3": "c9ad3ec36278e2a8dc3b51a9b1d9181415804786617a88a225bb35128c8f70b2",
    "predictive-v4": "2d0353930d6fb80861afefd1986127ad9e930ec21552b85bdaafebfe387022ae",
    "predictive-v5": "4993270c818e85a50a17d793a0865423aa67d7d5abc92e1c170ecf97b0607331",
    "predictive-v6": "ee144b8e479be68ececc058340db1008c8ba2cb7c0729e43f8bbfd2ea4bfe6f7",
    "predictive-v8": "e5f5422b11e39cea7304aa8c5476792a2ed1fbf653c9e221d5c6aa132130482b",
    "predictive-v5-split": "e9450bf0de84eeaf9ec8bc1c98f958e8136aae70011b7f0201df7112da342398",
    "predictive-no-volume": "be3575e1c77f960c643994540a15e38fc21e70d276dc043bbdc6ec319d592c44",
    "predictive-no-trap": "40bf47a6e843baa0b1c2114777089f6985c1c71a8821e43ffaf10606593fc834",
    "predictive-no-yield": "165c9db70534e550abb5b54ce9ef3a7e4ea9c91a6486c5add8afb37db17136e1",
    "predictive-v2": "1c7cd72bfa9bc549407d22f8484dc2b4dbc701eda9d8853d198e56e420487d4a",
    "predictive-scaled-evasion": "091047c323fafaf6430e315d631d124a2e5adc7f3c3f8850f01739a0a1310bba",
    "predictive-v1": "8c8f2669b9dfcc8f6cf69af56b589b389dec661fe86bdf4c27a3cac47145203b",
    "predictive-no-fit-fallback": "755a2f3811c61cece09884740d9ea2805a53ec6ac2f4452d6e640149037df48f",  # noqa: E501
    "predictive-no-gatekeeper": "5c4c2886667fed6dafaf0c204573ee773cd4b42f5e4d47590ef537e3206d822a",
    "predictive-no-evasion": "30cbb9a0be256ac6faac7fdcb4cdd4611482dffb747e59a28ae29d3bb8e4b040",
}
BENCHMARK_CALIBRATION = {
    "recommended": ("ce8c5bce3d008cf6", "match"),  # paper-recommended-v9 (added after them)
    "recommended-v3": ("4c7c2a99f01554ad", "match"),
    "recommended-v4": ("5dc3c2a35097b000", "match"),
    "recommended-v1": ("25aa9b8cf4b4e33f", "match"),
    "recommended-v2": ("fdb8510cde50e47d", "match"),
    "recommended-v5": ("6c69e37508b055d8", "match"),
    "recommended-v6": ("6a54d6d48563cc84", "match"),
    "recommended-v7": ("21023e85d0ab2e23", "match"),
    "recommended-v8": ("a016bb83458c74fd", "match"),
    "recommended-v9": ("ce8c5bce3d008cf6", "match"),
    "recommended-return-rows": ("4c7c2a99f01554ad", "any"),
    "recommended-v5-split": ("6c69e37508b055d8", "any"),
    "proposed": ("bfc2deae9965bf0d", "any"),
    "no-cp": ("bfc2deae9965bf0d", "any"),
    "no-volume": ("bfc2deae9965bf0d", "any"),
    "recommended-no-volume": ("25aa9b8cf4b4e33f", "any"),
    "recommended-no-robust": ("25aa9b8cf4b4e33f", "any"),
    "recommended-no-deadlock": ("25aa9b8cf4b4e33f", "any"),
    "recommended-marginal": ("25aa9b8cf4b4e33f", "any"),
    "predictive": ("55848acc56617ac2", "match"),  # dynamic-predictive-v8
    "predictive-v3": ("38e803fb78ef661e", "match"),
    "predictive-v4": ("0a9f0097fd862649", "match"),
    "predictive-v5": ("3df36e1cfb4faf48", "match"),
    "predictive-v6": ("744656c52559684d", "match"),
    "predictive-v8": ("55848acc56617ac2", "match"),
    "predictive-v5-split": ("3df36e1cfb4faf48", "any"),
    "predictive-no-volume": ("38e803fb78ef661e", "any"),
    "predictive-no-trap": ("38e803fb78ef661e", "any"),
    "predictive-no-yield": ("38e803fb78ef661e", "any"),
    "predictive-v2": ("b54f781f8f49f29c", "match"),
    "predictive-scaled-evasion": ("b54f781f8f49f29c", "any"),
    "predictive-v1": ("3ffef7463c13e58c", "match"),
    "predictive-no-fit-fallback": ("3ffef7463c13e58c", "any"),
    "predictive-no-gatekeeper": ("3ffef7463c13e58c", "any"),
    "predictive-no-evasion": ("3ffef7463c13e58c", "any"),
}
#: Every shipped calibration's fingerprint hash, pre-sectioning values (commit 2d5adad).
CALIBRATION_FINGERPRINTS = {
    "corridor-recommended-v1": "982423640e1dc60e",
    "corridor-recommended-v2": "98814b4eacc2ee43",
    "corridor-recommended-v3": "18608a7dad0bd8bf",
    "corridor-recommended-v4": "18340b2c7e58e45a",  # the -v4 ones: made after the sections
    "corridor-recommended-v5": "b62ad99bc49b6e95",  # so are the -v5 ones
    "corridor-recommended-v6": "3285175a0db17312",
    "corridor-recommended-v7": "fe0fb11ca517a47b",
    "corridor-recommended-v8": "0ae7c9f8d589ef9a",
    "corridor-recommended-v9": "631f1d32454abe0d",
    "corridor": "08e5c25e351260bf",
    "dense-recommended-v1": "334258cf06a5833a",
    "dense-recommended-v2": "2c7fb42931714402",
    "dense-recommended-v3": "383d50625d37c138",
    "dense-recommended-v4": "5f359cfe27b061b1",
    "dense-recommended-v5": "b596c3af6a800d7c",
    "dense-recommended-v6": "4b3d790fa86202e3",
    "dense-recommended-v7": "b3329aeb81389eb7",
    "dense-recommended-v8": "df98afa6cb753aba",
    "dense-recommended-v9": "417f7bf29fc9e578",
    "dense": "e23f5db03530cf79",
    "dynamic-predictive-v1": "3ffef7463c13e58c",
    "dynamic-predictive-v2": "b54f781f8f49f29c",
    "dynamic-predictive-v3": "38e803fb78ef661e",
    "dynamic-predictive-v4": "0a9f0097fd862649",
    "dynamic-predictive-v5": "3df36e1cfb4faf48",
    "dynamic-predictive-v6": "744656c52559684d",
    "dynamic-predictive-v8": "55848acc56617ac2",
    "dynamic-recommended-v1": "a9ff177ebd4ef9fd",
    "dynamic-recommended-v2": "54697a8a47f7d33a",
    "dynamic-recommended-v3": "3ca4ae7c04e3dcd8",
    "dynamic-recommended-v4": "0d09ec225fa94120",
    "dynamic-recommended-v5": "eabaca964cd2a5de",
    "dynamic-recommended-v6": "f92e1d2224360dbb",
    "dynamic-recommended-v7": "4b8110afb32e1093",
    "dynamic-recommended-v8": "30604a4752ac7de5",
    "dynamic-recommended-v9": "9f2c4c69c233cb46",
    "dynamic": "6bb6ea4ec177f0b8",
    "paper-recommended-v1": "25aa9b8cf4b4e33f",
    "paper-recommended-v2": "fdb8510cde50e47d",
    "paper-recommended-v3": "4c7c2a99f01554ad",
    "paper-recommended-v4": "5dc3c2a35097b000",
    "paper-recommended-v5": "6c69e37508b055d8",
    "paper-recommended-v6": "6a54d6d48563cc84",
    "paper-recommended-v7": "21023e85d0ab2e23",
    "paper-recommended-v8": "a016bb83458c74fd",
    "paper-recommended-v9": "ce8c5bce3d008cf6",
    "paper": "bfc2deae9965bf0d",
    "realistic-recommended-v1": "2a1bd7f4877b311f",
    "realistic-recommended-v2": "6789e9e0767b9185",
    "realistic-recommended-v3": "d149b0a06bd5a42e",
    "realistic-recommended-v4": "24e58cc0bc327584",
    "realistic-recommended-v5": "8675b93e3f7f8ec8",
    "realistic-recommended-v6": "bdee6dd582191e9d",
    "realistic-recommended-v7": "f16c2bbf559a983b",
    "realistic-recommended-v8": "056bfe6fae53d349",
    "realistic-recommended-v9": "df95433980d15836",
    "realistic": "494d8bd0306b8145",
}


def _sha(cfg: FilterConfig) -> str:
    """How results hash a filter config (``agents.evaluation.provenance._sha`` of the flat dict
    without the keys added since at their old values, :meth:`FilterConfig.hashed_dict`)."""
    text = json.dumps(cfg.hashed_dict(), sort_keys=True, default=str, allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


# --- the sections -------------------------------------------------------------------------------

def test_the_sections_partition_the_keys():
    keys = [k for ks in SECTIONS.values() for k in ks]
    assert len(keys) == len(set(keys))  # every key in one section only
    assert keys == FIELDS  # and every key in one, in the class's order
    assert list(SECTIONS) == ["qp", "calibration", "perception", "rows", "deadlock", "tracking",
                              "evasion", "gatekeeper", "trap"]
    assert list(SECTION_TYPES) == list(SECTIONS)
    assert SECTION_OF["kappa_obstacle"] == "qp" and SECTION_OF["trap_replan"] == "trap"
    defaults = FilterConfig()
    for name, cls in SECTION_TYPES.items():
        fields = dataclasses.fields(cls)
        assert [f.name for f in fields] == list(SECTIONS[name])
        assert all(f.default == getattr(defaults, f.name) for f in fields)
    assert [f.name for f in dataclasses.fields(config.FilterSections)] == list(SECTIONS)


def test_the_class_blocks_are_the_sections():
    """Each ``# --- name: ...`` block of FilterConfig (the docs' reference) is one section."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("hook", ROOT / "docs" / "hooks" / "risknav.py")
    hook = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hook)
    _, blocks = hook.field_comments(FilterConfig)
    assert {first: title.split(":")[0] for first, title in blocks.items()} == {
        keys[0]: name for name, keys in SECTIONS.items()}


def test_sections_are_read_only_views_and_flat_names_still_work():
    cfg = PRESETS["predictive-v4"]
    s = cfg.sections
    assert s.qp.qp_weight == (1.0, 0.1) and s.trap.trap_horizon == 8.0
    assert s.perception.perception == cfg.perception == "segments"  # key and section share a name
    assert s.deadlock.deadlock_yield is True and cfg.deadlock_yield is True
    assert cfg.section("gatekeeper") == s.gatekeeper
    for name, keys in SECTIONS.items():
        section = getattr(s, name)
        assert dataclasses.asdict(section) == {k: getattr(cfg, k) for k in keys}
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(section, keys[0], None)
    with pytest.raises(ValueError, match="unknown filter config section 'qpp'"):
        cfg.section("qpp")
    import pickle

    assert pickle.loads(pickle.dumps(s)) == s


@pytest.mark.parametrize("pid", sorted(PRESETS))
def test_to_sections_round_trips(pid):
    cfg = PRESETS[pid]
    sections = cfg.to_sections()
    assert list(sections) == list(SECTIONS)
    assert {k: v for sec in sections.values() for k, v in sec.items()} == cfg.to_dict()
    assert FilterConfig.from_sections(sections) == cfg
    assert load_filter_config(sections | {"base": "paper"}) == cfg
    assert _sha(FilterConfig.from_sections(sections)) == PRESET_SHA256[pid]


def test_from_sections_starts_from_the_defaults_and_refuses_other_forms():
    cfg = FilterConfig.from_sections({"qp": {"kappa_obstacle": 2.0}, "trap": {}})
    assert cfg == dataclasses.replace(FilterConfig(), kappa_obstacle=2.0)
    with pytest.raises(ValueError, match=r"'kappa_obstacle' must be written in its section, "
                                         r"as qp\.kappa_obstacle"):
        FilterConfig.from_sections({"kappa_obstacle": 2.0})
    with pytest.raises(ValueError, match="no 'base'"):
        FilterConfig.from_sections({"base": "paper"})
    with pytest.raises(ValueError, match="mapping of sections"):
        FilterConfig.from_sections([("qp", {})])


# --- the preset files ---------------------------------------------------------------------------

def test_every_preset_is_pinned():
    assert set(PRESET_SHA256) == set(PRESETS)  # a new preset id: add its hash here
    assert config.PRESET_ALIASES == {"paper": "paper-v1", "predictive": "predictive-v8",
                                     "recommended": "recommended-v9"}


@pytest.mark.parametrize("pid", sorted(PRESET_SHA256))
def test_each_preset_means_what_it_meant_before_the_sections(pid):
    """The flat hash (what results record) of every preset is the pre-sectioning value."""
    assert _sha(PRESETS[pid]) == PRESET_SHA256[pid]
    assert _sha(load_filter_config(pid)) == PRESET_SHA256[pid]


@pytest.mark.parametrize("path", PRESET_FILES, ids=lambda p: p.stem)
def test_each_preset_file_is_sectioned_lists_every_key_once_and_round_trips(path):
    text = path.read_text()
    data = yaml.safe_load(text)
    assert list(data) == list(SECTIONS)  # the sections, in order, nothing else at the top
    for name, keys in SECTIONS.items():
        assert list(data[name]) == list(keys), name  # each key once, in its section
    # Each key is on one line of the file, in its section (the loader refuses a repeated key).
    for key in FIELDS:
        assert sum(line.startswith(f"  {key}:") for line in text.splitlines()) == 1, key
    cfg = PRESETS[path.stem]
    assert cfg.to_sections() == data
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a sectioned file loads without a deprecation
        assert load_filter_config(path) == cfg
    assert _sha(cfg) == PRESET_SHA256[path.stem]
    assert text.startswith(f"# Filter preset {path.stem}:")  # the comments stay


def test_a_preset_file_in_the_flat_form_is_refused(tmp_path, monkeypatch):
    flat = tmp_path / "flat-v1.yaml"
    flat.write_text(yaml.safe_dump(PRESETS["paper-v1"].to_dict()))
    monkeypatch.setattr(config, "PRESET_DIR", tmp_path)
    with pytest.raises(RuntimeError, match=r"must be written in its section"):
        config._load_preset("flat-v1")
    sections = PRESETS["paper-v1"].to_sections()
    del sections["trap"]["trap_replan"]
    flat.write_text(yaml.safe_dump(sections))
    with pytest.raises(RuntimeError, match=r"must list every key.*trap\.trap_replan"):
        config._load_preset("flat-v1")


# --- flat keys: deprecated, still loaded --------------------------------------------------------

def test_a_flat_key_loads_with_one_deprecation_warning_naming_its_section():
    with pytest.warns(DeprecationWarning) as record:
        cfg = load_filter_config({"base": "paper", "kappa_obstacle": 2.0})
    assert len(record) == 1
    message = str(record[0].message)
    assert "'kappa_obstacle'" in message and "qp.kappa_obstacle" in message
    assert record[0].filename == __file__  # it points at the caller, not at safety_filter
    assert cfg == load_filter_config({"base": "paper", "qp": {"kappa_obstacle": 2.0}})
    # One warning per flat key, each naming its own new place; a key and a section that share
    # a name are told apart by the value (a mapping is the section).
    with pytest.warns(DeprecationWarning) as record:
        both = load_filter_config({"base": "paper", "perception": "segments",
                                   "deadlock": {"deadlock": "circulation"}, "trap_window": 2.0})
    assert sorted(str(w.message).split("as ")[1].split(" ")[0] for w in record) == [
        "perception.perception", "trap.trap_window"]
    assert (both.perception, both.deadlock, both.trap_window) == ("segments", "circulation", 2.0)


def test_flat_keys_through_the_filter_and_a_yaml_file(tmp_path):
    with pytest.warns(DeprecationWarning, match=r"calibration\.inflate") as record:
        filt = CPVolumeCBFFilter(config={"base": "paper", "inflate": False})
    assert filt.config.inflate is False
    assert record[0].filename == __file__
    path = tmp_path / "f.yaml"
    path.write_text("base: paper\nkappa_obstacle: 2.0\n")
    with pytest.warns(DeprecationWarning, match=r"qp\.kappa_obstacle"):
        assert load_filter_config(path).kappa_obstacle == 2.0
    path.write_text("base: paper\nqp:\n  kappa_obstacle: 2.0\n  qp_weight: [1.0, 0.1]\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cfg = load_filter_config(path)
    assert (cfg.kappa_obstacle, cfg.qp_weight) == (2.0, (1.0, 0.1))


def test_keyword_overrides_are_flat_without_a_warning_or_sections():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a = load_filter_config("paper", inflate=False, trap_window=2.0)
        b = load_filter_config("paper", calibration={"inflate": False}, trap={"trap_window": 2.0})
        c = PRESETS["paper-v1"].replace(deadlock={"deadlock": "circulation"}, escape_gain=1.0)
        filt = CPVolumeCBFFilter(config="paper", inflate=False)
    assert a == b and not filt.config.inflate
    assert (c.deadlock, c.escape_gain) == ("circulation", 1.0)
    # An explicit delta replaces the calibration, written either way.
    assert load_filter_config("paper", calibration={"delta": 1.3}).calibration is None


@pytest.mark.parametrize(("mapping", "match"), [
    ({"qp": {"trap_window": 1.0}}, r"'trap_window' in section 'qp'.*belongs in section 'trap'"),
    ({"qp": {"nonsense": 1}}, r"'nonsense' in section 'qp'.*the keys of 'qp'"),
    ({"nonsense": 1}, r"unknown filter config key 'nonsense'"),
    ({"qp": 3.0}, r"section 'qp' must be a mapping"),
    ({"qp": {"kappa_obstacle": 2.0}, "kappa_obstacle": 2.0}, r"'kappa_obstacle' is given twice"),
    ({"qp": {"kappa_obstacle": -1.0}}, r"'kappa_obstacle' must be finite"),
    ({"rows": {"robust_rows": "yes"}}, r"'robust_rows' must be true or false"),
])
def test_bad_sectioned_mappings_name_the_key(mapping, match):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        with pytest.raises(ValueError, match=match):
            load_filter_config({"base": "paper", **mapping})


# --- the calibrations ---------------------------------------------------------------------------

def _preset_of(calibration: str) -> str:
    """The preset a shipped calibration was made for (``<world>[-<preset id>]``)."""
    world, _, pid = calibration.partition("-")
    return pid or "paper-v1"


def test_every_shipped_calibration_is_pinned():
    shipped = {p.stem for p in (ROOT / "safety_filter" / "calibrations").glob("*.json")}
    assert shipped == set(CALIBRATION_FINGERPRINTS)


@pytest.mark.parametrize("name", sorted(CALIBRATION_FINGERPRINTS))
def test_every_shipped_calibration_keeps_its_fingerprint_and_its_preset_accepts_it(name):
    from safety_filter import load_calibration

    cal = load_calibration(name)
    assert cal.fingerprint["hash"] == CALIBRATION_FINGERPRINTS[name]
    pid = _preset_of(name)
    sensor = {"range_noise": cal.env_config["range_noise_scale"],
              "max_range": cal.env_config["lidar_max_range"]}
    filt = CPVolumeCBFFilter(config=pid, calibration=cal, **sensor)  # calibration_loop "match"
    assert filt.calibration is cal and filt.calibration_loop == "match"


# --- the benchmark's methods, as data -----------------------------------------------------------

def test_the_methods_are_data_packaged_with_the_wheel():
    from agents.evaluation import METHODS, METHODS_FILE, load_methods

    assert METHODS_FILE == ROOT / "agents" / "methods.yaml"
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert "agents" in setuptools["packages"]
    assert "methods.yaml" in setuptools["package-data"]["agents"]
    data = yaml.safe_load(METHODS_FILE.read_text())
    assert list(data) == list(METHODS) == list(load_methods())
    assert set(METHODS) - {"unfiltered"} == set(METHOD_SHA256)  # a new method: pin it here
    for name, spec in data.items():
        for section in (spec.get("overrides") or {}).values():
            assert isinstance(section, dict), name  # overrides in their sections


@pytest.mark.parametrize("name", sorted(METHOD_SHA256))
def test_each_method_resolves_to_its_pre_sectioning_config(name):
    from agents.evaluation import METHODS

    method = METHODS[name]
    assert method.filtered and method.preset_id == METHOD_PRESET[name]
    kwargs = method.filter_kwargs()
    cfg = load_filter_config(kwargs.pop("config"),
                             **{k: v for k, v in kwargs.items() if k != "calibration_loop"})
    assert _sha(cfg) == METHOD_SHA256[name]


@pytest.mark.parametrize("name", sorted(BENCHMARK_SHA256))
def test_each_method_records_what_it_recorded_before_the_sections(name):
    """``risknav benchmark``'s provenance of each method: the same filter, the same calibration."""
    from agents.evaluation.benchmark import BenchmarkSettings, build_env
    from agents.evaluation.provenance import method_provenance

    world = "dynamic" if name.startswith("predictive") else "paper"
    settings = BenchmarkSettings(config=world, calibration=world, methods=[name])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        prov = method_provenance(settings, name, build_env)
    assert prov["filter_config_sha256"] == BENCHMARK_SHA256[name]
    assert (prov["calibration_fingerprint"], prov["calibration_loop"]) == \
        BENCHMARK_CALIBRATION[name]


def test_a_bad_methods_file_is_refused_naming_the_method(tmp_path):
    from agents.evaluation import load_methods

    path = tmp_path / "methods.yaml"
    for text, match in (
        ("m:\n  label: M\n  preset: paper\n  overrides: {inflate: false}\n",
         r"method 'm'.*'inflate' must be written in its section, as calibration\.inflate"),
        ("m:\n  label: M\n  preset: paper-v9\n", "method 'm'.*unknown filter preset 'paper-v9'"),
        ("m:\n  label: M\n  preset: paper\n  overrides: {qp: {kappa_obstacle: -1}}\n",
         "kappa_obstacle"),
        ("m:\n  label: M\n  preset: paper\n  calibration_loop: maybe\n", "calibration_loop"),
        ("m:\n  label: M\n  filtered: false\n  preset: paper\n", "unfiltered method has no"),
        ("m:\n  preset: paper\n", "'label'"),
        ("m:\n  label: M\n  preset: paper\n  colour: red\n", r"unknown keys \['colour'\]"),
    ):
        path.write_text(text)
        with pytest.raises(ValueError, match=match):
            load_methods(path)
    path.write_text("m:\n  label: M\n  preset: paper\n  overrides: {qp: {volume_cbf: false}}\n")
    method = load_methods(path)["m"]
    assert method.overrides == (("volume_cbf", False),) and not method.volume_cbf


def test_the_perception_and_tracking_stages_are_built_from_their_sections():
    from safety_filter.perception.denoise import ScanFusion
    from safety_filter.perception.segmentation import SETTINGS, SegmentTracker
    from safety_filter.perception.tracking import ObstacleTracker
    from safety_filter.robot_state import RobotState

    cfg = load_filter_config("predictive-v4").replace(track_window=11, max_obstacle_speed=1.5,
                                                       fusion_scans=3, ray_window=1)
    robot = RobotState.from_config(cfg, 0.1, 0.5, np.array([-1.0, -0.5]),
                                   np.array([1.0, 0.5]), np.array([1.0, 0.1]))
    assert isinstance(robot.fusion, ScanFusion)
    assert (robot.fusion.horizon, robot.fusion.window) == (3, 1)
    assert isinstance(robot.tracker, ObstacleTracker) and robot.tracker.window == 11
    assert robot.tracker.max_speed == 1.5
    assert isinstance(robot.segments, SegmentTracker) and robot.segments.max_speed == 1.5
    assert robot.segments.gate == SETTINGS["gate"]
