"""Config files: one ConfigError that names the file, the key and what is allowed."""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from quad_core.airframe import Airframe, Propulsion, load_airframe
from quad_core.config import ConfigError, load, load_yaml
from quad_core.scenario import load_sections
from quad_smc.controller import load_preset
from quad_smc.scenario import SmcScenario
from quad_tools.scenario import Scenario, load_scenario

AIRFRAME = {
    'name': 'test_frame',
    'mass_kg': 2.0,
    'gravity_m_s2': 9.8,
    'inertia_kg_m2': [1.25, 1.25, 2.5],
    'drag_n_s_m': [0.012, 0.012, 0.012],
    'arm_m': 0.35,
    'torque_coefficient_m': 0.035,
    'propulsion': {'kv_rad_s_per_v': 102.6, 'voltage_max_v': 11.1,
                   'thrust_coefficient': 1.0e-5, 'time_constant_s': 0.002},
}
PRESET = {
    'name': 'test_preset',
    'lambdas': [0.5, 0.5, 1.0, 0.3, 0.3, 0.3],
    'gains': 'fixed',
    'beta': [0.1] * 6,
    'reaching_law': 'sign',
}
SCENARIO = {
    'airframe': 'test_frame',
    'controller': 'test_preset',
    'plant': 'paper',
    'duration_s': 10.0,
    'settle_s': 1.0,
    'trajectory': {'type': 'helix'},
}
PLUS_ROTORS = [{'x_m': 0.35, 'y_m': 0.0, 'spin': 'ccw'}, {'x_m': -0.35, 'y_m': 0.0, 'spin': 'ccw'},
               {'x_m': 0.0, 'y_m': -0.35, 'spin': 'cw'}, {'x_m': 0.0, 'y_m': 0.35, 'spin': 'cw'}]


def write(tmp_path: Path, data, name: str = 'file.yaml') -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def changed(base: dict, **changes) -> dict:
    """A deep copy of base; a change to None removes the key, 'a.b' reaches into a mapping."""
    data = copy.deepcopy(base)
    for dotted, value in changes.items():
        *parents, key = dotted.split('__')
        node = data
        for p in parents:
            node = node[p]
        if value is None:
            node.pop(key)
        else:
            node[key] = value
    return data


def airframe_error(tmp_path: Path, **changes) -> str:
    path = write(tmp_path, changed(AIRFRAME, **changes))
    with pytest.raises(ConfigError) as info:
        load_airframe(path)
    message = str(info.value)
    assert str(path) in message, message
    return message


def field_meta(cls: type, name: str) -> dict:
    return next(f.metadata for f in dataclasses.fields(cls) if f.name == name)


# --- the valid files load ------------------------------------------------------------------------

def test_a_valid_airframe_loads_with_its_values(tmp_path):
    frame = load_airframe(write(tmp_path, AIRFRAME))
    assert frame.mass_kg == AIRFRAME['mass_kg']
    assert frame.inertia_kg_m2 == tuple(AIRFRAME['inertia_kg_m2'])
    assert frame.propulsion.kv_rad_s_per_v == AIRFRAME['propulsion']['kv_rad_s_per_v']
    assert frame.rotors is None


def test_an_integer_is_accepted_for_a_float_key(tmp_path):
    frame = load_airframe(write(tmp_path, changed(AIRFRAME, mass_kg=2)))
    assert isinstance(frame.mass_kg, float)
    assert frame.mass_kg == 2.0


def test_a_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)


# --- unknown keys --------------------------------------------------------------------------------

def test_unknown_key_names_file_and_key_and_lists_the_allowed_keys(tmp_path):
    message = airframe_error(tmp_path, mass=2.0)
    assert 'mass: unknown key' in message
    allowed = message.split('allowed:')[1]
    for f in dataclasses.fields(Airframe):
        assert f.name in allowed


def test_unknown_nested_key_names_its_path_and_the_nested_allowed_keys(tmp_path):
    message = airframe_error(tmp_path, propulsion__kv=980)
    assert 'propulsion.kv: unknown key' in message
    allowed = message.split('allowed:')[1]
    for f in dataclasses.fields(Propulsion):
        assert f.name in allowed
    assert 'mass_kg' not in allowed


# --- types ---------------------------------------------------------------------------------------

def test_wrong_type_names_the_key_and_the_value(tmp_path):
    message = airframe_error(tmp_path, mass_kg='two')
    assert 'mass_kg: must be a number' in message
    assert "'two'" in message


@pytest.mark.parametrize('value', [True, False])
def test_a_bool_is_not_a_number(tmp_path, value):
    message = airframe_error(tmp_path, mass_kg=value)
    assert 'mass_kg: must be a number' in message


@pytest.mark.parametrize('value', [1, 0, 'yes', 'true'])
def test_a_number_or_string_is_not_a_bool(tmp_path, value):
    path = write(tmp_path, changed(SCENARIO, start_on_reference=value))
    with pytest.raises(ConfigError, match=r'start_on_reference: must be true or false') as info:
        load_scenario(path)
    assert str(path) in str(info.value)


def test_a_mapping_where_a_number_belongs(tmp_path):
    message = airframe_error(tmp_path, arm_m={'value': 0.35})
    assert 'arm_m: must be a number' in message


@pytest.mark.parametrize('value', [math.nan, math.inf, -math.inf])
def test_non_finite_numbers_are_rejected(tmp_path, value):
    message = airframe_error(tmp_path, arm_m=value)
    assert 'arm_m: must be in' in message


# --- ranges --------------------------------------------------------------------------------------

def test_out_of_range_shows_the_allowed_range_with_its_unit(tmp_path):
    meta = field_meta(Airframe, 'arm_m')
    message = airframe_error(tmp_path, arm_m=meta['high'] * 2)
    assert f"arm_m: must be in (0, {meta['high']:g}] {meta['unit']}" in message
    assert repr(meta['high'] * 2) in message


@pytest.mark.parametrize('mass', [0.0, -2.0, -1e-9])
def test_non_positive_mass_is_rejected(tmp_path, mass):
    message = airframe_error(tmp_path, mass_kg=mass)
    assert 'mass_kg: must be in (0,' in message


def test_range_ends_are_open_or_closed_as_declared(tmp_path):
    high = field_meta(Airframe, 'arm_m')['high']
    assert load_airframe(write(tmp_path, changed(AIRFRAME, arm_m=high))).arm_m == high
    # drag is closed at 0: a drag-free airframe is allowed.
    assert load_airframe(write(tmp_path, changed(AIRFRAME, drag_n_s_m=[0, 0, 0]))).drag_n_s_m \
        == (0.0, 0.0, 0.0)
    airframe_error(tmp_path, arm_m=0.0)


def test_nested_value_out_of_range_names_the_nested_path(tmp_path):
    message = airframe_error(tmp_path, propulsion__kv_rad_s_per_v=-980.0)
    assert 'propulsion.kv_rad_s_per_v: must be in (0, 10000] rad/s/V' in message
    assert '-980' in message


def test_list_item_out_of_range_names_its_index(tmp_path):
    message = airframe_error(tmp_path, inertia_kg_m2=[1.25, -1.0, 2.5])
    assert 'inertia_kg_m2[1]: must be in (0,' in message


def test_list_item_of_the_wrong_type_names_its_index(tmp_path):
    message = airframe_error(tmp_path, drag_n_s_m=[0.01, 'x', 0.01])
    assert 'drag_n_s_m[1]: must be a number' in message


# --- required keys, list lengths -----------------------------------------------------------------

def test_missing_required_key(tmp_path):
    message = airframe_error(tmp_path, arm_m=None)
    assert 'arm_m: required key is missing' in message


def test_missing_required_nested_key(tmp_path):
    message = airframe_error(tmp_path, propulsion__thrust_coefficient=None)
    assert 'propulsion.thrust_coefficient: required key is missing' in message


def test_defaulted_key_may_be_omitted(tmp_path):
    frame = load_airframe(write(tmp_path, changed(AIRFRAME, gravity_m_s2=None,
                                                  propulsion__voltage_max_v=None)))
    defaults = {f.name: f.default for f in dataclasses.fields(Airframe)}
    assert frame.gravity_m_s2 == defaults['gravity_m_s2']
    prop_defaults = {f.name: f.default for f in dataclasses.fields(Propulsion)}
    assert frame.propulsion.voltage_max_v == prop_defaults['voltage_max_v']


@pytest.mark.parametrize('value', [[1.25, 1.25], [1.25, 1.25, 2.5, 1.0]])
def test_list_of_the_wrong_length(tmp_path, value):
    message = airframe_error(tmp_path, inertia_kg_m2=value)
    assert f'inertia_kg_m2: must be a list of 3 values, got {len(value)}' in message


def test_a_scalar_where_a_list_belongs(tmp_path):
    message = airframe_error(tmp_path, inertia_kg_m2=1.25)
    assert 'inertia_kg_m2: must be a list' in message


def test_a_preset_needs_six_betas(tmp_path):
    path = write(tmp_path, changed(PRESET, beta=[0.1] * 5))
    with pytest.raises(ConfigError, match=r'beta: must be a list of 6 values, got 5'):
        load_preset(path)


# --- tagged unions -------------------------------------------------------------------------------

def test_tagged_union_with_an_unknown_type_lists_the_types(tmp_path):
    path = write(tmp_path, changed(SCENARIO, trajectory={'type': 'spiral'}))
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    message = str(info.value)
    assert str(path) in message
    assert 'trajectory.type: must be one of helix, hover, segments' in message
    assert "'spiral'" in message


def test_tagged_union_without_a_type(tmp_path):
    path = write(tmp_path, changed(SCENARIO, trajectory={'radius_m': 0.05}))
    with pytest.raises(ConfigError, match=r'trajectory\.type: must be one of'):
        load_scenario(path)


def test_tagged_union_in_a_list_names_the_item(tmp_path):
    path = write(tmp_path, changed(SCENARIO, disturbances=[
        {'type': 'impulse', 't_s': 1.0, 'axis': 'x', 'peak_n': 1.0}, {'type': 'gust'}]))
    with pytest.raises(ConfigError, match=r'disturbances\[1\]\.type: must be one of impulse'):
        load_scenario(path)


def test_tagged_union_member_keys_are_checked(tmp_path):
    path = write(tmp_path, changed(SCENARIO, trajectory={'type': 'helix', 'radius': 1.0}))
    with pytest.raises(ConfigError, match=r'trajectory\.radius: unknown key \(allowed: radius_m'):
        load_scenario(path)


def test_tagged_union_member_choice_is_checked(tmp_path):
    path = write(tmp_path, changed(SCENARIO, disturbances=[
        {'type': 'impulse', 't_s': 1.0, 'axis': 'w', 'peak_n': 1.0}]))
    with pytest.raises(ConfigError, match=r'disturbances\[0\]\.axis: must be one of x, y, z'):
        load_scenario(path)


# A `type:` that is a list or mapping is unhashable: still a ConfigError, so `quad sim` exits 2.
@pytest.mark.parametrize('tag', [['helix'], {'helix': None}])
def test_tagged_union_with_an_unhashable_type_is_a_config_error(tmp_path, tag):
    path = write(tmp_path, changed(SCENARIO, trajectory={'type': tag}))
    with pytest.raises(ConfigError, match=r'trajectory\.type: must be one of'):
        load_scenario(path)


# Unknown keys of mixed types (a number and a string) are still reported, not a TypeError.
def test_unknown_keys_of_mixed_types_are_a_config_error(tmp_path):
    data = changed(AIRFRAME)
    data[3] = 'x'
    data['bogus'] = 'y'
    path = tmp_path / 'mixed.yaml'
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(ConfigError, match='unknown key'):
        load_airframe(path)


# --- cross-field checks --------------------------------------------------------------------------

def test_singular_mixer_from_rotors_all_ccw(tmp_path):
    rotors = [dict(r, spin='ccw') for r in PLUS_ROTORS]
    message = airframe_error(tmp_path, rotors=rotors)
    assert 'rotors:' in message
    assert 'singular' in message


def test_explicit_plus_rotors_match_the_default_layout(tmp_path):
    explicit = load_airframe(write(tmp_path, changed(AIRFRAME, rotors=PLUS_ROTORS)))
    default = load_airframe(write(tmp_path, AIRFRAME, 'default.yaml'))
    np.testing.assert_allclose(explicit.mixer, default.mixer, atol=1e-15)


def test_rotor_spin_must_be_a_known_direction(tmp_path):
    rotors = copy.deepcopy(PLUS_ROTORS)
    rotors[2]['spin'] = 'clockwise'
    message = airframe_error(tmp_path, rotors=rotors)
    assert 'rotors[2].spin: must be one of ccw, cw' in message


def test_propulsion_too_weak_to_hover(tmp_path):
    prop = AIRFRAME['propulsion']
    # Just below the hover lift m g / 4 at the voltage limit.
    hover = AIRFRAME['mass_kg'] * AIRFRAME['gravity_m_s2'] / 4
    weak = 0.99 * hover / (prop['kv_rad_s_per_v'] * prop['voltage_max_v']) ** 2
    message = airframe_error(tmp_path, propulsion__thrust_coefficient=weak)
    assert 'propulsion:' in message
    assert 'hover' in message
    load_airframe(write(tmp_path, changed(AIRFRAME, propulsion__thrust_coefficient=weak * 1.03),
                        'strong_enough.yaml'))


def test_preset_needs_law_shape_for_a_smooth_law(tmp_path):
    path = write(tmp_path, changed(PRESET, reaching_law='sat'))
    with pytest.raises(ConfigError, match=r'law_shape: required for reaching_law sat') as info:
        load_preset(path)
    assert str(path) in str(info.value)


def test_preset_with_fixed_gains_needs_beta(tmp_path):
    path = write(tmp_path, changed(PRESET, beta=None))
    with pytest.raises(ConfigError, match=r"beta: required when gains is 'fixed'"):
        load_preset(path)


def test_unknown_reaching_law_lists_the_laws(tmp_path):
    path = write(tmp_path, changed(PRESET, reaching_law='twisting'))
    with pytest.raises(ConfigError, match=r'reaching_law: must be one of sign, sat, tanh'):
        load_preset(path)


def test_scenario_settle_must_be_below_duration(tmp_path):
    path = write(tmp_path, changed(SCENARIO, settle_s=10.0))
    with pytest.raises(ConfigError, match=r'settle_s: must be below duration_s'):
        load_scenario(path)


def test_scenario_plant_step_must_divide_the_control_period(tmp_path):
    path = write(tmp_path, changed(SCENARIO, control_rate_hz=300.0))
    with pytest.raises(ConfigError, match=r'plant_step_s: must divide the control period'):
        load_scenario(path)


# --- files ---------------------------------------------------------------------------------------

def test_invalid_yaml_names_the_file(tmp_path):
    path = tmp_path / 'broken.yaml'
    path.write_text('name: x\nmass_kg: [1.0, 2.0\n')
    with pytest.raises(ConfigError) as info:
        load_airframe(path)
    assert str(path) in str(info.value)
    assert 'invalid YAML' in str(info.value)


def test_a_file_that_is_not_a_mapping(tmp_path):
    path = tmp_path / 'list.yaml'
    path.write_text('- 1\n- 2\n')
    with pytest.raises(ConfigError, match='must be a mapping') as info:
        load_airframe(path)
    assert str(path) in str(info.value)


def test_an_empty_file(tmp_path):
    path = tmp_path / 'empty.yaml'
    path.write_text('')
    with pytest.raises(ConfigError) as info:
        load_airframe(path)
    assert str(path) in str(info.value)


def test_a_missing_file_names_the_file(tmp_path):
    path = tmp_path / 'missing.yaml'
    with pytest.raises(ConfigError) as info:
        load_airframe(path)
    assert str(path) in str(info.value)


def test_an_unknown_name_names_it_and_where_it_was_looked_for(tmp_path, monkeypatch):
    (tmp_path / 'airframes').mkdir()
    monkeypatch.setenv('QUAD_CONFIG_DIR', str(tmp_path))
    with pytest.raises(ConfigError) as info:
        load_airframe('no_such_frame')
    message = str(info.value)
    assert 'no_such_frame' in message
    assert str(tmp_path / 'airframes') in message


def test_a_name_resolves_through_the_config_dir(tmp_path, monkeypatch):
    (tmp_path / 'airframes').mkdir()
    write(tmp_path / 'airframes', changed(AIRFRAME, mass_kg=3.0), 'heavy.yaml')
    monkeypatch.setenv('QUAD_CONFIG_DIR', str(tmp_path))
    assert load_airframe('heavy').mass_kg == 3.0


@pytest.mark.parametrize('text, value', [('1e-3', 1e-3), ('-2.5E+2', -250.0), ('1_0e-1', 1.0),
                                         ('.5', 0.5), ('3', 3), ('1e', '1e'), ('e3', 'e3')])
def test_an_exponent_without_a_dot_is_a_float(tmp_path, text, value):
    """YAML 1.1 wants a dot in a float's mantissa and reads ``1e-3`` as a string; users mean
    the float. Integers stay integers and words stay strings."""
    path = tmp_path / 'value.yaml'
    path.write_text(f'value: {text}\n')
    assert load_yaml(path) == {'value': value}
    assert type(load_yaml(path)['value']) is type(value)


def test_plant_step_written_1e_3_is_accepted(tmp_path):
    path = tmp_path / 'scenario.yaml'
    path.write_text(yaml.safe_dump(changed(SCENARIO, plant='rigid_body'))
                    + 'plant_step_s: 1e-3\ncontrol_rate_hz: 5e2\n')
    scenario = load(Scenario, path)
    assert scenario.plant_step_s == 1e-3 and scenario.control_rate_hz == 500.0


def test_a_binary_file_names_the_file(tmp_path):
    path = tmp_path / 'frame.yaml'
    path.write_bytes(b'\x89PNG\r\n\x1a\n\x00\xff' + bytes(range(256)))
    with pytest.raises(ConfigError, match='not a UTF-8 text file') as info:
        load_airframe(path)
    assert str(path) in str(info.value)
    assert '\n' not in str(info.value)


def test_invalid_yaml_is_one_line(tmp_path):
    path = tmp_path / 'broken.yaml'
    path.write_text('name: x\nmass_kg: [1.0, 2.0\n')
    with pytest.raises(ConfigError) as info:
        load_airframe(path)
    assert '\n' not in str(info.value) and 'line' in str(info.value)


@pytest.mark.parametrize('loader', ['tools', 'node'])
def test_an_unknown_airframe_or_controller_names_the_scenario_file_and_key(tmp_path,
                                                                         monkeypatch, loader):
    """The name of a file that does not exist is an error in the scenario, at its key; the
    nodes' reading of their own sections checks the same."""
    config = tmp_path / 'config'
    for kind in ('airframes', 'controllers'):
        (config / kind).mkdir(parents=True)
    monkeypatch.setenv('QUAD_CONFIG_DIR', str(config))
    path = write(tmp_path, SCENARIO, 'scenario.yaml')

    def load_it():
        return load_scenario(path)[0] if loader == 'tools' else load_sections(SmcScenario, path)
    with pytest.raises(ConfigError, match=f'^{path}: airframe: test_frame: no such airframe'):
        load_it()
    write(config / 'airframes', AIRFRAME, 'test_frame.yaml')
    with pytest.raises(ConfigError,
                       match=f'^{path}: controller: test_preset: no such controller'):
        load_it()
    write(config / 'controllers', PRESET, 'test_preset.yaml')
    assert load_it().controller == 'test_preset'
