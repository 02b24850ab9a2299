"""VLM perception: annotation models, lenient parsing, trust filters, scene strings, class vocabularies."""

from vlmgloc.perception.annotations import (
    PERM_TAGS,
    Annotation,
    GroceryAnnotation,
    GroceryProduct,
    LabAnnotation,
    LabObject,
    annotation_to_dict,
    empty_annotation,
)
from vlmgloc.perception.classes import (
    GROCERY_CATEGORIES,
    LAB_CLASSES,
    class_vocabulary,
    grocery_category_of,
    lab_class_of,
)
from vlmgloc.perception.filtering import filter_annotation
from vlmgloc.perception.parsing import (
    ParseResult,
    annotation_from_dict,
    normalize_perm,
    parse_annotation_data,
    parse_vlm_text,
)
from vlmgloc.perception.scene import (
    SceneItem,
    item_string,
    normalize_item_text,
    parse_scene_string,
    scene_items,
    scene_string,
    scene_string_from_annotation,
)

__all__ = [
    "PERM_TAGS",
    "Annotation",
    "GroceryAnnotation",
    "GroceryProduct",
    "LabAnnotation",
    "LabObject",
    "ParseResult",
    "annotation_from_dict",
    "annotation_to_dict",
    "empty_annotation",
    "normalize_perm",
    "parse_annotation_data",
    "parse_vlm_text",
    "GROCERY_CATEGORIES",
    "LAB_CLASSES",
    "class_vocabulary",
    "grocery_category_of",
    "lab_class_of",
    "filter_annotation",
    "SceneItem",
    "item_string",
    "normalize_item_text",
    "scene_items",
    "scene_string",
    "scene_string_from_annotation",
    "parse_scene_string",
]
