"""The grocery catalogue: categories, brands, product names in the style of an Indian grocery store.

A store stocks a random subset of ``brand x product`` pairs (``MDH Pav Bhaji Masala``); brands are
shared across categories the way real ones are (Swad sells lentils, rice, spices and frozen food),
and many products exist from several brands, so a product's name alone is not always unique.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "CATEGORIES",
    "PAPER_CATEGORIES",
    "CATEGORY_NEIGHBOURS",
    "BRAND_VARIANTS",
    "NAME_VARIANTS",
    "Product",
    "CategorySpec",
    "CATALOGUE",
    "draw_products",
]

PAPER_CATEGORIES = (
    "Spices",
    "Lentils",
    "Beverages",
    "Snacks",
    "Oil",
    "Tea",
    "Rice",
    "Flour",
    "Condiments",
    "Sweets",
    "Frozen",
    "Dairy",
    "Personal Care",
    "Household",
)
"""The 14 categories named in the paper's grocery prompt (Appendix I)."""

CATEGORIES = PAPER_CATEGORIES + ("Noodles", "Ready-to-Eat", "Biscuits", "Dry Fruits", "Pooja Items", "Papad")
"""20 categories: the paper's 14 plus six every Indian grocery store has (the FCS-MCL baseline tracks 20)."""

CATEGORY_NEIGHBOURS: dict[str, tuple[str, ...]] = {
    "Spices": ("Condiments", "Ready-to-Eat"),
    "Lentils": ("Rice", "Flour", "Dry Fruits"),
    "Beverages": ("Tea", "Dairy"),
    "Snacks": ("Sweets", "Biscuits", "Papad"),
    "Oil": ("Dairy", "Condiments"),
    "Tea": ("Beverages",),
    "Rice": ("Lentils", "Flour"),
    "Flour": ("Rice", "Lentils"),
    "Condiments": ("Spices", "Ready-to-Eat"),
    "Sweets": ("Snacks", "Dairy", "Frozen"),
    "Frozen": ("Dairy", "Ready-to-Eat"),
    "Dairy": ("Frozen", "Beverages"),
    "Personal Care": ("Household", "Pooja Items"),
    "Household": ("Personal Care",),
    "Noodles": ("Ready-to-Eat", "Snacks"),
    "Ready-to-Eat": ("Frozen", "Condiments", "Spices"),
    "Biscuits": ("Snacks", "Sweets"),
    "Dry Fruits": ("Snacks", "Sweets"),
    "Pooja Items": ("Household",),
    "Papad": ("Snacks",),
}
"""Categories a VLM plausibly reports instead (a ready-to-eat curry read as Spices, papad as Snacks)."""

BRAND_VARIANTS: dict[str, tuple[str, ...]] = {
    "Haldiram's": ("Haldirams", "Haldiram"),
    "Mother's Recipe": ("Mothers Recipe", "Mother's"),
    "24 Mantra": ("24 Mantra Organic",),
    "Tata Sampann": ("Tata",),
    "Brooke Bond": ("Red Label", "Brooke Bond Red Label"),
    "Aashirvaad": ("Aashirwad", "Ashirvaad"),
    "Wagh Bakri": ("Waghbakri",),
    "Surf Excel": ("Surf",),
    "India Gate": ("IndiaGate",),
    "Kitchens of India": ("ITC Kitchens of India",),
    "Mangaldeep": ("ITC Mangaldeep",),
    "Bikano": ("Bikanervala",),
}

NAME_VARIANTS: dict[str, tuple[str, ...]] = {
    "Dal": ("Daal",),
    "Chana": ("Channa",),
    "Chole": ("Chhole", "Chholey"),
    "Chilli": ("Chili",),
    "Ladoo": ("Laddu",),
    "Rasgulla": ("Rasogolla",),
    "Atta": ("Aata", "Flour"),
    "Sooji": ("Suji", "Rava"),
    "Rajma": ("Rajmah",),
    "Moong": ("Mung",),
    "Urad": ("Udad",),
    "Toor": ("Tuvar", "Arhar"),
    "Khakhra": ("Khakra",),
    "Agarbatti": ("Agarbathi",),
    "Paratha": ("Parotha",),
    "Jeera": ("Cumin",),
    "Haldi": ("Turmeric",),
    "Elaichi": ("Cardamom",),
    "Kaju": ("Cashew",),
    "Badam": ("Almond",),
    "Masala": ("Masala Mix",),
    "Pickle": ("Achar",),
    "Ghee": ("Clarified Butter",),
    "Dahi": ("Curd",),
    "Besan": ("Gram Flour",),
    "Makhana": ("Fox Nuts",),
    "Biscuits": ("Cookies",),
    "Sev": ("Sevai",),
}
"""Spelling and transliteration variants a VLM reads off the same package."""


@dataclass(frozen=True)
class CategorySpec:
    brands: tuple[str, ...]
    bases: tuple[str, ...]
    sizes: tuple[str, ...]
    colours: tuple[str, ...]


CATALOGUE: dict[str, CategorySpec] = {
    "Spices": CategorySpec(
        ("MDH", "Everest", "Swad", "Deep", "Laxmi", "Badshah", "Catch", "Shan", "Ahmed"),
        (
            "Garam Masala",
            "Chana Masala",
            "Pav Bhaji Masala",
            "Kitchen King Masala",
            "Chaat Masala",
            "Haldi Powder",
            "Red Chilli Powder",
            "Kashmiri Chilli Powder",
            "Coriander Powder",
            "Jeera Powder",
            "Jeera Seeds",
            "Sambar Masala",
            "Biryani Masala",
            "Tandoori Masala",
            "Rajma Masala",
            "Meat Masala",
            "Chicken Masala",
            "Shahi Paneer Masala",
            "Deggi Mirch",
            "Amchur Powder",
            "Hing",
            "Kasuri Methi",
            "Black Pepper Powder",
            "Elaichi Green",
            "Cloves",
            "Mustard Seeds",
            "Fennel Seeds",
            "Ajwain",
            "Chole Masala",
            "Jaljeera Powder",
            "Nihari Masala",
            "Karahi Masala",
            "Fish Curry Masala",
            "Dal Makhani Masala",
            "Sabzi Masala",
        ),
        ("50g", "100g", "200g", "500g"),
        ("red", "orange", "yellow", "green", "brown"),
    ),
    "Lentils": CategorySpec(
        ("Swad", "Laxmi", "Deep", "Jiva", "24 Mantra", "Tata Sampann", "Patanjali"),
        (
            "Toor Dal",
            "Moong Dal",
            "Chana Dal",
            "Urad Dal",
            "Masoor Dal",
            "Yellow Vatana (Peas)",
            "Kabuli Chana",
            "Rajma (Red Kidney Beans)",
            "Moth Beans",
            "Black Eyed Peas",
            "Val Dal",
            "Kala Chana",
            "Moong Whole",
            "Urad Gota",
            "Toor Dal Oily",
            "Green Vatana",
            "Mixed Dal",
            "Masoor Whole",
            "Moong Dal Chilka",
        ),
        ("2lb", "4lb", "8lb"),
        ("clear", "yellow", "green", "orange"),
    ),
    "Rice": CategorySpec(
        ("Daawat", "India Gate", "Kohinoor", "Swad", "Laxmi", "Royal", "Tilda", "24 Mantra"),
        (
            "Basmati Rice",
            "Sona Masoori Rice",
            "Brown Basmati Rice",
            "Ponni Rice",
            "Idli Rice",
            "Matta Rice",
            "Jeera Rice",
            "Extra Long Basmati Rice",
            "Kolam Rice",
            "Poha (Flattened Rice)",
        ),
        ("4lb", "10lb", "20lb"),
        ("white", "gold", "red", "green"),
    ),
    "Flour": CategorySpec(
        ("Aashirvaad", "Pillsbury", "Sujata", "Swad", "Laxmi", "Deep", "24 Mantra", "Patanjali"),
        (
            "Whole Wheat Atta",
            "Multigrain Atta",
            "Besan",
            "Rice Flour",
            "Sooji",
            "Maida",
            "Bajra Flour",
            "Jowar Flour",
            "Ragi Flour",
            "Makki Atta",
            "Sharbati Atta",
            "Idli Rava",
            "Sabudana",
        ),
        ("2lb", "4lb", "10lb", "20lb"),
        ("brown", "white", "yellow", "red"),
    ),
    "Oil": CategorySpec(
        ("Jiva", "Fortune", "Dhara", "KTC", "Amul", "Patanjali", "Swad", "Laxmi"),
        (
            "Mustard Oil",
            "Sunflower Oil",
            "Groundnut Oil",
            "Sesame Oil",
            "Coconut Oil",
            "Pure Ghee",
            "Desi Ghee",
            "Kachi Ghani Mustard Oil",
            "Rice Bran Oil",
            "Organic Mustard Oil",
            "Castor Oil",
        ),
        ("500ml", "1L", "2L", "5L"),
        ("yellow", "gold", "green", "clear"),
    ),
    "Tea": CategorySpec(
        ("Tata", "Brooke Bond", "Wagh Bakri", "Taj Mahal", "Girnar", "Society", "Patanjali"),
        (
            "Masala Chai",
            "Assam Tea",
            "Darjeeling Tea",
            "Elaichi Chai",
            "Green Tea",
            "Premium Leaf Tea",
            "Ginger Tea",
            "Kadak Chai",
            "Dust Tea",
            "Tulsi Green Tea",
            "Instant Tea Premix",
        ),
        ("250g", "500g", "1kg", "100 bags"),
        ("red", "green", "gold", "blue"),
    ),
    "Beverages": CategorySpec(
        ("Parle", "Dabur", "Hamdard", "Haldiram's", "Amul", "Swad", "Paper Boat"),
        (
            "Mango Drink",
            "Rose Sharbat",
            "Lychee Juice",
            "Guava Juice",
            "Mango Lassi",
            "Badam Milk",
            "Jaljeera Drink",
            "Nimbu Pani",
            "Kokum Sharbat",
            "Thandai",
            "Falooda Mix",
            "Masala Soda",
            "Coconut Water",
            "Aam Panna",
            "Rooh Afza Syrup",
        ),
        ("200ml", "330ml", "750ml", "1L"),
        ("orange", "red", "green", "yellow", "pink"),
    ),
    "Snacks": CategorySpec(
        ("Haldiram's", "Bikaji", "Bikano", "Deep", "Balaji", "Garden", "Jabsons"),
        (
            "Aloo Bhujia",
            "Bhujia Sev",
            "Moong Dal Namkeen",
            "Navratan Mix",
            "Khatta Meetha",
            "Masala Peanuts",
            "Chakli",
            "Mathri",
            "Banana Chips",
            "Chana Jor Garam",
            "Ratlami Sev",
            "Cornflakes Mixture",
            "Soya Sticks",
            "Kaju Mixture",
            "Gathiya",
            "Methi Khakhra",
            "Masala Khakhra",
            "Punjabi Tadka",
            "Shahi Mixture",
            "Diet Chivda",
        ),
        ("150g", "200g", "400g", "1kg"),
        ("yellow", "red", "orange", "green", "blue"),
    ),
    "Sweets": CategorySpec(
        ("Haldiram's", "Bikaji", "Gits", "Bikano", "Deep", "Ahmed", "MTR"),
        (
            "Gulab Jamun",
            "Rasgulla",
            "Soan Papdi",
            "Kaju Katli",
            "Rasmalai",
            "Besan Ladoo",
            "Motichoor Ladoo",
            "Milk Cake",
            "Petha",
            "Peanut Chikki",
            "Jalebi Mix",
            "Gajar Halwa",
            "Peda",
            "Mysore Pak",
            "Gulab Jamun Mix",
            "Kheer Mix",
        ),
        ("250g", "500g", "1kg"),
        ("pink", "gold", "red", "orange"),
    ),
    "Condiments": CategorySpec(
        ("Mother's Recipe", "Priya", "Ahmed", "Deep", "Swad", "Maggi", "Ching's", "Laxmi", "Shan"),
        (
            "Mango Pickle",
            "Lime Pickle",
            "Mixed Pickle",
            "Garlic Pickle",
            "Green Chilli Pickle",
            "Tamarind Chutney",
            "Mint Chutney",
            "Mango Chutney",
            "Tamarind Paste",
            "Ginger Garlic Paste",
            "Gongura Pickle",
            "Tomato Ketchup",
            "Schezwan Chutney",
            "Gunpowder Chutney",
            "Amla Pickle",
        ),
        ("300g", "500g", "1kg"),
        ("red", "green", "yellow", "orange", "brown"),
    ),
    "Frozen": CategorySpec(
        ("Deep", "Haldiram's", "Swad", "Vadilal", "Kawan", "Sumeru", "Shana"),
        (
            "Frozen Paratha",
            "Malabar Paratha",
            "Aloo Tikki",
            "Punjabi Samosa",
            "Paneer Tikka",
            "Frozen Peas",
            "Vegetable Biryani",
            "Malai Kulfi",
            "Methi Thepla",
            "Frozen Okra",
            "Frozen Drumsticks",
            "Grated Coconut",
            "Spring Roll",
            "Aloo Paratha",
            "Mango Kulfi",
            "Tandoori Roti",
        ),
        ("5 pcs", "10 pcs", "400g", "1kg"),
        ("blue", "red", "white", "green"),
    ),
    "Dairy": CategorySpec(
        ("Amul", "Nanak", "Gopi", "Deep", "Mother Dairy", "Verka"),
        (
            "Paneer",
            "Ghee",
            "Dahi",
            "Sweet Lassi",
            "Shrikhand",
            "Butter",
            "Khoa",
            "Malai Paneer",
            "Chaas",
            "Mishti Doi",
            "Cheese Slices",
            "Mango Shrikhand",
        ),
        ("200g", "400g", "1lb", "2lb"),
        ("white", "blue", "red", "yellow"),
    ),
    "Personal Care": CategorySpec(
        ("Dabur", "Himalaya", "Patanjali", "Parachute", "Vicco", "Medimix", "Godrej", "Bajaj"),
        (
            "Neem Face Wash",
            "Almond Hair Oil",
            "Herbal Toothpaste",
            "Sandalwood Soap",
            "Coconut Hair Oil",
            "Amla Hair Oil",
            "Kajal",
            "Henna Powder",
            "Ayurvedic Shampoo",
            "Rose Water",
            "Aloe Vera Gel",
            "Turmeric Cream",
            "Red Toothpowder",
        ),
        ("100ml", "200ml", "75g", "150g"),
        ("green", "blue", "white", "red"),
    ),
    "Household": CategorySpec(
        ("Vim", "Surf Excel", "Rin", "Ghadi", "Lizol", "Harpic", "Good Knight", "Patanjali", "Nirma"),
        (
            "Dishwash Bar",
            "Dishwash Gel",
            "Detergent Powder",
            "Floor Cleaner",
            "Toilet Cleaner",
            "Mosquito Coil",
            "Steel Scrubber",
            "Naphthalene Balls",
            "Detergent Bar",
            "Glass Cleaner",
        ),
        ("500g", "1kg", "500ml", "1L"),
        ("green", "blue", "yellow", "red"),
    ),
    "Noodles": CategorySpec(
        ("Maggi", "Ching's", "Top Ramen", "Yippee", "Patanjali", "Bambino", "Wai Wai"),
        (
            "Masala Noodles",
            "Hakka Noodles",
            "Atta Noodles",
            "Schezwan Noodles",
            "Cup Noodles Masala",
            "Rice Vermicelli",
            "Roasted Vermicelli",
            "Chowmein Noodles",
            "Curry Noodles",
        ),
        ("70g", "280g", "4 pack", "12 pack"),
        ("yellow", "red", "orange", "green"),
    ),
    "Ready-to-Eat": CategorySpec(
        ("MTR", "Haldiram's", "Gits", "Kitchens of India", "Swad", "Deep", "Tasty Bite", "Ashoka"),
        (
            "Dal Makhani",
            "Palak Paneer",
            "Paneer Butter Masala",
            "Pindi Chole",
            "Dal Tadka",
            "Rajma Masala",
            "Navratan Korma",
            "Vegetable Pulao",
            "Bisi Bele Bath",
            "Aloo Matar",
            "Kadhi Pakora",
            "Upma Mix",
            "Poha Mix",
            "Dosa Mix",
            "Idli Mix",
            "Dhokla Mix",
            "Pav Bhaji",
        ),
        ("300g", "285g", "500g"),
        ("orange", "red", "green", "brown"),
    ),
    "Biscuits": CategorySpec(
        ("Parle", "Britannia", "Sunfeast", "Priyagold", "Haldiram's", "Bikaji"),
        (
            "Glucose Biscuits",
            "Marie Biscuits",
            "Cashew Cookies",
            "Bourbon Cream Biscuits",
            "Salted Crackers",
            "Elaichi Rusk",
            "Milk Rusk",
            "Jeera Biscuits",
            "Nankhatai",
            "Coconut Biscuits",
            "Chocolate Chip Cookies",
            "Butter Cookies",
            "Cream Wafers",
            "Fruit Cake",
            "Osmania Biscuits",
        ),
        ("100g", "200g", "400g", "800g"),
        ("yellow", "red", "blue", "brown", "orange"),
    ),
    "Dry Fruits": CategorySpec(
        ("Swad", "Laxmi", "Deep", "Nutraj", "Happilo", "Haldiram's"),
        (
            "Kaju Whole",
            "Badam Whole",
            "Pistachios",
            "Golden Raisins",
            "Walnut Kernels",
            "Medjool Dates",
            "Anjeer (Dried Figs)",
            "Makhana",
            "Dried Apricots",
            "Mixed Dry Fruits",
            "Charoli",
            "Black Raisins",
            "Roasted Chana",
            "Watermelon Seeds",
        ),
        ("200g", "400g", "1lb", "2lb"),
        ("clear", "gold", "brown", "purple"),
    ),
    "Pooja Items": CategorySpec(
        ("Cycle", "Mangaldeep", "Zed Black", "Patanjali", "Hem", "Deep"),
        (
            "Agarbatti",
            "Camphor Tablets",
            "Cotton Wicks",
            "Diya Oil",
            "Dhoop Sticks",
            "Kumkum",
            "Sandalwood Powder",
            "Havan Samagri",
            "Puja Ghee",
            "Rose Agarbatti",
            "Sambrani Cups",
        ),
        ("1 box", "50 sticks", "100g", "200ml"),
        ("red", "purple", "gold", "orange", "blue"),
    ),
    "Papad": CategorySpec(
        ("Lijjat", "Bikaji", "Haldiram's", "Deep", "Swad", "Ambika"),
        (
            "Urad Papad",
            "Moong Papad",
            "Punjabi Masala Papad",
            "Garlic Papad",
            "Jeera Papad",
            "Red Chilli Papad",
            "Rice Papad",
            "Khichiya Papad",
            "Sabudana Papad",
            "Appalam",
        ),
        ("200g", "400g", "7oz"),
        ("red", "yellow", "white", "green"),
    ),
}


@dataclass(frozen=True)
class Product:
    """One distinct product (a SKU) of the store."""

    product_id: str
    brand: str
    base: str
    category: str
    size: str
    colour: str

    @property
    def name(self) -> str:
        """The name on the package, ``brand + product`` (``MDH Pav Bhaji Masala``)."""
        return f"{self.brand} {self.base}"


def draw_products(counts: dict[str, int], rng: np.random.Generator) -> list[Product]:
    """A store's assortment: ``counts[category]`` distinct brand x product pairs per category.

    A category asking for more products than its catalogue holds gets every pair once (the store
    then repeats products across its shelves, as small stores do).
    """
    products: list[Product] = []
    for category in CATEGORIES:
        want = int(counts.get(category, 0))
        if want <= 0:
            continue
        spec = CATALOGUE[category]
        pairs = [(b, p) for b in spec.brands for p in spec.bases]
        pick = rng.choice(len(pairs), size=min(want, len(pairs)), replace=False)
        for index in pick:
            brand, base = pairs[int(index)]
            products.append(
                Product(
                    product_id=f"sku{len(products):04d}",
                    brand=brand,
                    base=base,
                    category=category,
                    size=str(spec.sizes[int(rng.integers(len(spec.sizes)))]),
                    colour=str(spec.colours[int(rng.integers(len(spec.colours)))]),
                )
            )
    return products
