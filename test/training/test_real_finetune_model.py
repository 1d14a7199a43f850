"""``models/tcsfm_real_finetune.pt``: the sim-to-real fine-tuning of MODEL_CARD.md."""

from pathlib import Path

import torch
import yaml

from tcsfm_ros.core.checkpoint import load_checkpoint
from tcsfm_ros.shipped_model import find_shipped_model, SHIPPED_MODEL_NAME

MODELS = Path(__file__).resolve().parents[2] / 'models'


def test_the_second_file_is_the_bag_recipe_from_the_shipped_model():
    shipped = load_checkpoint(MODELS / SHIPPED_MODEL_NAME)
    tuned = load_checkpoint(MODELS / 'tcsfm_real_finetune.pt')
    assert find_shipped_model([MODELS]) == MODELS / SHIPPED_MODEL_NAME   # still the default
    raw = torch.load(MODELS / 'tcsfm_real_finetune.pt', map_location='cpu', weights_only=True)
    assert {t.dtype for t in raw['depth_state_dict'].values() if t.is_floating_point()} == \
        {torch.float16}
    recipe = yaml.safe_load((MODELS.parent / 'config' / 'train_bag.yaml').read_text())
    assert tuned.config.model == shipped.config.model
    training = tuned.metadata['training']
    assert training['data']['source'] == 'bag' and training['data']['val_fraction'] == \
        recipe['data']['val_fraction']
    assert training['data']['train_sequences'] == [
        'bags/kitti06_0-50/kitti06_0-50.mcap', 'real_video/udacity_highway_clip/bag']
    assert training['train']['init_checkpoint'] == recipe['train']['init_checkpoint'] == \
        f'models/{SHIPPED_MODEL_NAME}'
    assert (tuned.metadata['step'], tuned.metadata['total_steps']) == (400, 400)
    assert tuned.config.loss.supervised_depth_weight == 0 == \
        tuned.config.loss.supervised_pose_weight
    changed = [name for name, value in tuned.depth_state_dict.items()
               if not torch.equal(value, shipped.depth_state_dict[name])]
    assert changed, 'fine-tuning left the depth network as it was'
    tuned.networks()  # loads strictly
