"""One shipped-model lookup for vo_node, tcsfm replay and tcsfm demo."""

from pathlib import Path

from tcsfm_ros import replay
from tcsfm_ros.shipped_model import (find_shipped_model, no_model_message, shipped_model_dirs,
                                     SHIPPED_MODEL_NAME)


def test_the_named_model_wins_then_the_first_sorted_checkpoint(tmp_path):
    empty, other, shipped = tmp_path / 'empty', tmp_path / 'other', tmp_path / 'shipped'
    for folder in (empty, other, shipped):
        folder.mkdir()
    assert find_shipped_model([empty]) is None
    (other / 'b.pt').write_bytes(b'')
    (other / 'a.pt').write_bytes(b'')
    (other / 'notes.txt').write_text('not a model')
    assert find_shipped_model([empty, other]) == other / 'a.pt'
    (shipped / 'a.pt').write_bytes(b'')
    (shipped / SHIPPED_MODEL_NAME).write_bytes(b'')
    assert find_shipped_model([shipped, other]) == shipped / SHIPPED_MODEL_NAME
    # The first folder holding any checkpoint decides.
    assert find_shipped_model([other, shipped]) == other / 'a.pt'


def test_folders_include_the_checkout_and_replay_uses_the_same_lookup():
    folders = shipped_model_dirs()
    checkout = Path(__file__).resolve().parent.parent / 'models'
    assert checkout in folders and len(set(folders)) == len(folders)
    assert replay.find_default_model() == find_shipped_model()
    assert SHIPPED_MODEL_NAME in no_model_message() and str(checkout) in no_model_message()


def test_the_shipped_model_is_the_recorded_fp16_file_of_the_synthetic_recipe():
    import torch
    import yaml

    from tcsfm_ros.core.checkpoint import load_checkpoint
    from tcsfm_ros.training.export import verify_sums

    models = Path(__file__).resolve().parent.parent / 'models'
    sums = dict(verify_sums(models))  # the default, and the second file of MODEL_CARD.md
    assert sums == {SHIPPED_MODEL_NAME: True, 'tcsfm_real_finetune.pt': True,
                    'tcsfm_synthetic_wide.pt': True}
    raw = torch.load(models / SHIPPED_MODEL_NAME, map_location='cpu', weights_only=True)
    assert {t.dtype for t in raw['depth_state_dict'].values() if t.is_floating_point()} == \
        {torch.float16}
    assert not [key for key in raw['depth_state_dict'] if '.fc.' in key]
    checkpoint = load_checkpoint(models / SHIPPED_MODEL_NAME)
    recipe = yaml.safe_load((models.parent / 'config' / 'train_synthetic.yaml').read_text())
    model = checkpoint.config.model
    assert (model.image_height, model.image_width, model.encoder_width) == \
        (recipe['model']['image_height'], recipe['model']['image_width'],
         recipe['model']['encoder_width'])
    assert list(model.egomotion_channels) == recipe['model']['egomotion_channels']
    assert checkpoint.config.egomotion.iterations == recipe['egomotion']['iterations']
    # The best-validation checkpoint of a run with the recipe's budget.
    assert checkpoint.metadata['total_steps'] == recipe['train']['steps']
    assert 0 < checkpoint.metadata['step'] <= recipe['train']['steps']
    assert checkpoint.config.loss.supervised_pose_norm == recipe['loss']['supervised_pose_norm']
    assert checkpoint.metadata['training']['train']['egomotion_lr'] == \
        float(recipe['train']['egomotion_lr'])
    assert checkpoint.config.loss.supervised_pose_weight == \
        recipe['loss']['supervised_pose_weight']
    assert checkpoint.metadata['heldout_config_hash'] == \
        '938664372da71567652b839e814e3b648e20ec6bc2ece946b728d36b66bedf97'
    checkpoint.networks()  # loads strictly


def test_the_wide_model_is_the_fp16_file_of_the_widened_world_recipe():
    import yaml

    from tcsfm_ros.core.checkpoint import load_checkpoint

    models = Path(__file__).resolve().parent.parent / 'models'
    checkpoint = load_checkpoint(models / 'tcsfm_synthetic_wide.pt')
    recipe = yaml.safe_load((models.parent / 'config' / 'train_wide_finetune.yaml').read_text())
    assert checkpoint.metadata['half'] and checkpoint.metadata['total_steps'] == \
        recipe['train']['steps']
    training = checkpoint.metadata['training']
    assert training['train']['init_checkpoint'] == 'models/tcsfm_synthetic.pt'
    for key in ('speed_factor', 'frame_rate_hz', 'camera_height_m', 'pitch_deg', 'roll_deg',
                'hfov_deg', 'train_sequences'):
        assert list(training['data'][key]) == recipe['data'][key]
    model = checkpoint.config.model
    assert (model.image_height, model.image_width, model.encoder_width) == (64, 192, 16)
    checkpoint.networks()  # loads strictly
