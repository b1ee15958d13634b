"""Any local Hugging Face image-text-to-text checkpoint as a navigator: NaVILA prompt, 8 frames, greedy text.

The checkpoint is loaded with ``AutoProcessor`` + ``AutoModelForImageTextToText`` (falling back to the
class its config names), strictly from local files. The prompt is built as chat content parts so that each
model's own chat template places its image tokens; processors without a chat template get the plain
prompt with their image token in each slot. What a family's processor needs to take a query's frames
differently lives in one table, `IMAGE_INPUTS`, keyed by the checkpoint's ``model_type``.
"""

from __future__ import annotations

import importlib.util
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType

import numpy as np
import torch
import transformers
from PIL import Image
from transformers import AutoConfig, AutoModelForImageTextToText, AutoProcessor

from vla_bridge.actions import NavAction, parse_action
from vla_bridge.constrain import Trie, answer_trie, prefix_allowed_tokens_fn
from vla_bridge.errors import NavigatorError
from vla_bridge.history import NUM_FRAMES, select_frames
from vla_bridge.navigator import Navigator
from vla_bridge.observation import Observation
from vla_bridge.prompt import NAVILA_PROMPT_TEMPLATE, prompt_parts, prompt_text, validate_template
from vla_bridge.prompt_fit import context_tokens, fit_instructions

#: NaVILA's Habitat evaluator generates at most 32 new tokens
DEFAULT_MAX_NEW_TOKENS = 32
_DTYPES = {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}
#: strictly local: no Hub download, and no Hub kernels, which transformers 5 fetches by default on a CUDA
#: machine ('kernels-community/activation'): offline, loading failed there
LOCAL_LOAD = {"local_files_only": True, "use_kernels": False}


@dataclass(frozen=True)
class ImageInputs:
    """How one family's processor takes the frames of a query."""

    #: images grouped in one list per prompt (else one flat list for the batch)
    per_prompt: bool = False
    #: image slots in the prompt's text; False: the processor places the images itself
    in_text: bool = True
    #: extra keyword arguments of the processor call
    processor_options: Mapping[str, object] = field(default_factory=dict)


#: config.model_type -> its handling; every other family takes `ImageInputs()`
IMAGE_INPUTS: Mapping[str, ImageInputs] = MappingProxyType(
    {
        # one tile per frame: by default the processor splits each image into up to 4 x 4 tiles + a global one
        "idefics3": ImageInputs(processor_options={"do_image_splitting": False}),
        "smolvlm": ImageInputs(processor_options={"do_image_splitting": False}),
        # PaliGemma was trained with its images before the text; its processor puts them there
        "paligemma": ImageInputs(per_prompt=True, in_text=False),
    }
)
#: what a processor may return that is not a model input at inference (PaliGemma's training labels)
NOT_MODEL_INPUTS = ("labels",)


def resolve_dtype(dtype: str | torch.dtype | None, device: str) -> torch.dtype:
    """``None``: float32 on CPU (half precision is slow or unsupported there), bfloat16 on accelerators."""
    if dtype is None:
        return torch.float32 if torch.device(device).type == "cpu" else torch.bfloat16
    if isinstance(dtype, torch.dtype):
        return dtype
    try:
        return _DTYPES[dtype]
    except KeyError:
        raise ValueError(f"dtype {dtype!r} is not one of {sorted(_DTYPES)}") from None


#: the processor part that needs torchvision in every family that has one, and what an image navigator
#: never uses
VIDEO_PROCESSOR = "video_processor"
TORCHVISION_FIX = (
    "install a torchvision built for this torch (https://pytorch.org/get-started/locally/), "
    "or give the checkpoint an image processor of the PIL backend"
)


def _image_only(processor_class: type) -> type:
    """`processor_class` (Qwen2-VL's, Qwen2.5-VL's) without its video processor: transformers' video
    processors need torchvision, which a CPU install of torch may lack, and frames go in as images."""

    class ImageOnlyProcessor(processor_class):
        def __init__(self, image_processor=None, tokenizer=None, chat_template=None, **kwargs):
            super().__init__(image_processor, tokenizer, None, chat_template=chat_template, **kwargs)

    ImageOnlyProcessor.__name__ = ImageOnlyProcessor.__qualname__ = f"ImageOnly{processor_class.__name__}"
    return ImageOnlyProcessor


def _processor_class(path: Path) -> type | None:
    """The transformers processor class of a checkpoint's family, None where transformers has none."""
    from transformers.models.auto.processing_auto import PROCESSOR_MAPPING_NAMES

    model_type = _config(path).model_type
    name = PROCESSOR_MAPPING_NAMES.get(model_type)
    return getattr(transformers, name, None) if isinstance(name, str) else None


def load_processor(path: Path):
    """The checkpoint's processor, built without its video processor where torchvision is missing;
    NavigatorError in one line, naming the fix, where it cannot be built."""
    processor_class = _processor_class(path)
    try:
        if (
            processor_class is not None
            and VIDEO_PROCESSOR in processor_class.get_attributes()
            and importlib.util.find_spec("torchvision") is None
        ):
            return _image_only(processor_class).from_pretrained(path, local_files_only=True)
        return AutoProcessor.from_pretrained(path, local_files_only=True)
    except (ImportError, OSError, ValueError, TypeError, AttributeError, KeyError) as exc:
        cause = " ".join(str(exc).split()) or type(exc).__name__
        fix = f"; {TORCHVISION_FIX}" if "torchvision" in cause.lower() else ""
        raise NavigatorError(f"hf:{path}: its processor cannot be built ({cause}){fix}") from exc


def _with_model_class(path: Path, config, build: Callable):
    """``build(cls)`` with AutoModelForImageTextToText, else with the transformers class the config names."""
    try:
        return build(AutoModelForImageTextToText)
    except ValueError as auto_error:
        architectures = config.architectures or []
        for name in architectures:
            model_class = getattr(transformers, name, None)
            if model_class is not None:
                return build(model_class)
        raise NavigatorError(
            f"hf:{path}: not an image-text-to-text checkpoint ({' '.join(str(auto_error).split())}); "
            f"its config names no known model class (architectures={architectures})"
        ) from auto_error


def _config(path: Path):
    from huggingface_hub.errors import StrictDataclassError  # a field of the wrong type

    try:
        return AutoConfig.from_pretrained(path, local_files_only=True)
    except (OSError, ValueError, TypeError, KeyError, StrictDataclassError) as exc:
        cause = f"{path / 'config.json'}: {' '.join(str(exc).split())}"
        raise NavigatorError(f"hf:{path}: its config cannot be read ({cause})") from exc


def _load_model(path: Path, dtype: torch.dtype) -> torch.nn.Module:
    return _with_model_class(
        path, _config(path), lambda cls: cls.from_pretrained(path, dtype=dtype, **LOCAL_LOAD)
    )


def model_skeleton(path: Path) -> torch.nn.Module:
    """The checkpoint's model on the meta device: its module tree (what a variant selects) without its
    weights, in no memory."""
    config = _config(path)

    def build(cls):
        return cls.from_config(config) if cls is AutoModelForImageTextToText else cls._from_config(config)

    with torch.device("meta"):
        return _with_model_class(path, config, build)


def check_options(
    device: str, dtype: str | torch.dtype | None, max_new_tokens: int, prompt_template: str
) -> None:
    """ValueError naming the option HFNavigator would refuse."""
    try:
        torch.device(device)
    except (RuntimeError, ValueError, TypeError) as exc:
        raise ValueError(f"device {device!r} is not a torch device ({exc})") from None
    resolve_dtype(dtype, device)
    if not isinstance(max_new_tokens, int) or isinstance(max_new_tokens, bool) or max_new_tokens < 1:
        raise ValueError(f"max_new_tokens must be a positive integer, got {max_new_tokens!r}")
    validate_template(prompt_template)


def check_checkpoint(
    path: Path,
    device: str = "cpu",
    dtype: str | torch.dtype | None = None,
    max_new_tokens: int = DEFAULT_MAX_NEW_TOKENS,
    prompt_template: str = NAVILA_PROMPT_TEMPLATE,
    num_frames: int = NUM_FRAMES,
    constrain_actions: bool = False,
) -> torch.nn.Module:
    """What `HFNavigator` would refuse for these arguments, found without loading the weights: its
    options, its processor, its model class. The model's `model_skeleton`."""
    check_options(device, dtype, max_new_tokens, prompt_template)
    load_processor(path)
    return model_skeleton(path)


class HFNavigator(Navigator):
    """A local image-text-to-text model driven with NaVILA's prompt and frame-history rule. With
    ``constrain_actions`` its generation may only write NaVILA's answers (`vla_bridge.constrain`)."""

    def __init__(
        self,
        path: str | Path,
        device: str = "cpu",
        dtype: str | torch.dtype | None = None,
        max_new_tokens: int = DEFAULT_MAX_NEW_TOKENS,
        prompt_template: str = NAVILA_PROMPT_TEMPLATE,
        num_frames: int = NUM_FRAMES,
        constrain_actions: bool = False,
    ):
        path = Path(path)
        if not (path / "config.json").is_file():
            raise NavigatorError(f"hf:{path}: no config.json there; expected a local checkpoint directory")
        check_options(device, dtype, max_new_tokens, prompt_template)
        self.path = path
        model = _load_model(path, resolve_dtype(dtype, device))
        self._attach(load_processor(path), model, device, max_new_tokens, prompt_template, num_frames)
        if constrain_actions:
            self._constrain()

    @classmethod
    def from_model(
        cls,
        processor,
        model: torch.nn.Module,
        *,
        device: str = "cpu",
        max_new_tokens: int = DEFAULT_MAX_NEW_TOKENS,
        answers: Sequence[str] | None = None,
    ) -> HFNavigator:
        """A navigator of a model built in memory (`vla_bridge.shaped`), with NaVILA's prompt; its
        generation constrained to `answers` where given."""
        check_options(device, model.dtype, max_new_tokens, NAVILA_PROMPT_TEMPLATE)
        navigator = cls.__new__(cls)
        navigator.path = None
        navigator._attach(processor, model, device, max_new_tokens, NAVILA_PROMPT_TEMPLATE, NUM_FRAMES)
        if answers is not None:
            navigator._constrain(answers)
        return navigator

    def _attach(
        self,
        processor,
        model: torch.nn.Module,
        device: str,
        max_new_tokens: int,
        prompt_template: str,
        num_frames: int,
    ) -> None:
        self.device = torch.device(device)
        self.max_new_tokens = max_new_tokens
        self.prompt_template = prompt_template
        self.num_frames = num_frames
        self.processor = processor
        self._tokenizer = getattr(self.processor, "tokenizer", self.processor)
        # decoder-only models continue the prompt, so batched prompts must be padded on the left
        self._tokenizer.padding_side = "left"
        self._image_token = getattr(self.processor, "image_token", None) or "<image>"
        self._special_tokens = sorted(
            {*self._tokenizer.all_special_tokens, self._image_token}, key=len, reverse=True
        )
        self.model = model.to(self.device).eval()
        self.image_inputs = IMAGE_INPUTS.get(self.model.config.model_type, ImageInputs())
        context = context_tokens(self._tokenizer, self.model.config.get_text_config())
        #: the most prompt tokens a query may have, leaving room for its answer (None: no bound)
        self.prompt_budget_tokens = None if context is None else context - max_new_tokens
        self._answers: Trie | None = None

    def _constrain(self, answers: Sequence[str] = ()) -> None:
        """Generation limited to `answers` (NaVILA's, where none are given), each then end of sequence."""
        eos = self._tokenizer.eos_token_id
        if eos is None:
            raise NavigatorError(f"{self.path}: constraining answers needs an end-of-sequence token")

        def encode(text: str) -> list[int]:
            return self._tokenizer(text, add_special_tokens=False)["input_ids"]

        self._answers = answer_trie(encode, eos, answers)

    def clean(self, instruction: str) -> str:
        """The instruction with the tokenizer's special tokens blanked: an instruction must not smuggle in
        image slots or turn ends."""
        for token in self._special_tokens:
            instruction = instruction.replace(token, " ")
        return instruction

    def render(self, instruction: str) -> str:
        """The text the processor gets for a cleaned instruction: the template, rendered by the chat
        template."""
        parts = prompt_parts(instruction, self.prompt_template, self.num_frames - 1)
        if not self.image_inputs.in_text:  # the slots' line breaks go with them
            text = "".join(p["text"] for p in parts if p["type"] == "text")
            parts = [{"type": "text", "text": re.sub(r"\s*\n\s*", " ", text)}]
        if getattr(self.processor, "chat_template", None):
            messages = [{"role": "user", "content": parts}]
            return self.processor.apply_chat_template(messages, add_generation_prompt=True, tokenize=False)
        return prompt_text(parts, self._image_token)

    def prompt(self, instruction: str) -> str:
        """The text the processor gets for one query, before any cut to fit the context."""
        return self.render(self.clean(instruction))

    def _frames(self, observations: Sequence[Observation]) -> list:
        per_prompt = [
            [
                Image.fromarray(np.ascontiguousarray(f, dtype=np.uint8))
                for f in select_frames(o.frames, self.num_frames)
            ]
            for o in observations
        ]
        return per_prompt if self.image_inputs.per_prompt else [i for group in per_prompt for i in group]

    def encode_fitted(self, observations: Sequence[Observation]) -> tuple[dict, list[int]]:
        """The processor's output for these observations, on the model's device and dtype, each
        instruction cut to fit the context (vla_bridge.prompt_fit); and the tokens cut from each."""
        images = self._frames(observations)
        last: dict = {}

        def prompt_lengths(instructions: list[str]) -> list[int]:
            last["inputs"] = self.processor(
                text=[self.render(i) for i in instructions],
                images=images,
                return_tensors="pt",
                padding=True,
                **self.image_inputs.processor_options,
            )
            return last["inputs"]["attention_mask"].sum(dim=1).tolist()

        _, dropped = fit_instructions(
            [self.clean(o.instruction) for o in observations],
            prompt_lengths,
            tokenizer=self._tokenizer,
            budget_tokens=self.prompt_budget_tokens,
        )
        inputs = last["inputs"]
        for key in NOT_MODEL_INPUTS:
            inputs.pop(key, None)
        return inputs.to(self.device, dtype=self.model.dtype), dropped

    def encode_batch(self, observations: Sequence[Observation]) -> dict:
        """The processor's output for these observations, on the model's device and dtype."""
        return self.encode_fitted(observations)[0]

    def encode(self, observation: Observation) -> dict:
        """One observation as the model's inputs (what compression calibrates on)."""
        return self.encode_batch([observation])

    def generate_text(self, observations: Sequence[Observation]) -> list[str]:
        """Greedy answers, one per observation, generated as one batch."""
        return self._generate(observations)[0]

    def _generate(self, observations: Sequence[Observation]) -> tuple[list[str], list[int]]:
        """The answers and the instruction tokens cut from each query's prompt."""
        if not observations:
            return [], []
        inputs, dropped = self.encode_fitted(observations)
        pad_id = self._tokenizer.pad_token_id
        if pad_id is None:
            pad_id = self._tokenizer.eos_token_id
        constrained = {}
        if self._answers is not None:
            prompt_len, eos = inputs["input_ids"].shape[1], self._tokenizer.eos_token_id
            constrained["prefix_allowed_tokens_fn"] = prefix_allowed_tokens_fn(self._answers, prompt_len, eos)
        with torch.inference_mode():
            out = self.model.generate(
                **inputs,
                max_new_tokens=self.max_new_tokens,
                do_sample=False,
                num_beams=1,
                pad_token_id=pad_id,
                **constrained,
            )
        new_tokens = out[:, inputs["input_ids"].shape[1] :]
        texts = [t.strip() for t in self._tokenizer.batch_decode(new_tokens, skip_special_tokens=True)]
        return texts, dropped

    def answer_tokens(self, text: str) -> list[int]:
        """An answer's token ids as the model would generate them: its text, then end of sequence."""
        ids = self._tokenizer(text, add_special_tokens=False)["input_ids"]
        eos = self._tokenizer.eos_token_id
        return list(ids) + ([] if eos is None else [eos])

    def score_answers(self, inputs: Mapping, answers: Sequence[Sequence[int]]) -> list:
        """Teacher-forced, one forward pass for the batch: for each query, the model's next-token
        log-probabilities (answer tokens x vocabulary, float32 numpy) at each token of the given answer.
        `inputs` are the queries' `encode_batch`, by this navigator or one with the same processor (variants
        of one model share one encoding), and are left as they were. Positions follow the attention mask
        as in `generate`, so left padding does not shift them."""
        inputs = transformers.BatchFeature(dict(inputs)).to(self.device, dtype=self.model.dtype)  # a copy
        prompt_len = inputs["input_ids"].shape[1]
        width = max(len(a) for a in answers)
        pad_id = self._tokenizer.pad_token_id or 0
        answer_ids = torch.full((len(answers), width), pad_id, dtype=inputs["input_ids"].dtype)
        answer_mask = torch.zeros((len(answers), width), dtype=inputs["attention_mask"].dtype)
        for i, answer in enumerate(answers):
            answer_ids[i, : len(answer)] = torch.as_tensor(list(answer))
            answer_mask[i, : len(answer)] = 1
        inputs["input_ids"] = torch.cat([inputs["input_ids"], answer_ids.to(self.device)], dim=1)
        inputs["attention_mask"] = torch.cat([inputs["attention_mask"], answer_mask.to(self.device)], dim=1)
        positions = (inputs["attention_mask"].long().cumsum(-1) - 1).clamp(min=0)
        with torch.inference_mode():
            logits = self.model(**inputs, position_ids=positions).logits
        # the logits at position t predict token t + 1: the answer's from the prompt's last token on
        logprobs = torch.log_softmax(logits[:, prompt_len - 1 : prompt_len - 1 + width].float(), dim=-1)
        return [logprobs[i, : len(a)].cpu().numpy() for i, a in enumerate(answers)]

    def act(self, observation: Observation) -> NavAction:
        return self.act_batch([observation])[0]

    def act_batch(self, observations: Sequence[Observation]) -> list[NavAction]:
        texts, dropped = self._generate(observations)
        return [
            replace(parse_action(text), instruction_tokens_dropped=n)
            for text, n in zip(texts, dropped, strict=True)
        ]

    def close(self) -> None:
        self.model = None
        if torch.cuda.is_available():
            torch.cuda.empty_cache()
