# A class and its score (confidence).
string class_id
float64 score
